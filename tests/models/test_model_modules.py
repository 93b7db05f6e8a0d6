"""The building blocks against the equations they implement (eqs. (9)-(11), Table I)."""

import pytest
import torch
import torch.nn.functional as F

from prinet.models.backbone import IMAGENET_MEAN, IMAGENET_STD
from prinet.models.bottleneck import DeterministicBottleneck, VariationalBottleneck
from prinet.models.encoders import DepthEncoder, DepthStem, ImageEncoder
from prinet.models.fusion import ResidualAttentionFusion
from prinet.models.heads import ResidualRegressor
from prinet.models.pointnet import PointNetEncoder


def lin(layer, x):
    return x @ layer.weight.T + layer.bias


def test_raf_matches_eqs_9_10_and_pre_branch():
    torch.manual_seed(0)
    raf = ResidualAttentionFusion()
    x_c, x_l = torch.randn(4, 128), torch.rand(4, 128)
    x_f = torch.cat([x_c, x_l], 1)
    w_c = torch.sigmoid(lin(raf.gate_c.fc2, F.relu(lin(raf.gate_c.fc1, x_f))))
    w_l = torch.sigmoid(lin(raf.gate_l.fc2, F.relu(lin(raf.gate_l.fc1, x_f))))
    expected = F.relu(lin(raf.pre, torch.cat([x_c * (1 + w_c), x_l * (1 + w_l)], 1)))
    torch.testing.assert_close(raf(x_c, x_l), expected)


def test_raf_gates_are_cross_modal_and_residual():
    raf = ResidualAttentionFusion()
    with torch.no_grad():
        for gate in (raf.gate_c, raf.gate_l):
            gate.fc2.weight.zero_()
            gate.fc2.bias.fill_(0.0)  # w = sigmoid(0) = 0.5 everywhere
        raf.pre.weight.copy_(torch.eye(128, 256))  # keep the x^c half only
        raf.pre.bias.zero_()
    x_c = torch.rand(3, 128)
    torch.testing.assert_close(raf(x_c, torch.rand(3, 128)), 1.5 * x_c)  # x + x * 0.5
    # With live gates, w^c depends on x^l too: changing only the depth feature changes the image half.
    raf = ResidualAttentionFusion()
    with torch.no_grad():
        raf.pre.weight.copy_(torch.eye(128, 256))
    assert not torch.allclose(raf(x_c, torch.rand(3, 128)), raf(x_c, torch.rand(3, 128)))


def test_residual_regressor_adds_to_base_estimate():
    reg = ResidualRegressor(8)
    z, y_img = torch.randn(5, 8), torch.randn(5, 3)
    expected = y_img + lin(reg.residual.fc2, F.relu(lin(reg.residual.fc1, z)))  # eq. (11)
    torch.testing.assert_close(reg(z, y_img), expected)
    with torch.no_grad():
        reg.residual.fc2.weight.zero_()
        reg.residual.fc2.bias.zero_()
    assert torch.equal(reg(z, y_img), y_img)


def test_vib_reparameterisation_statistics():
    torch.manual_seed(0)
    vib = VariationalBottleneck(4).train()
    mu_true, sigma2_true = torch.tensor([1.0, -2.0, 0.0, 3.0]), torch.tensor([1.0, 2.0, 0.25, 4.0])
    with torch.no_grad():
        vib.mu.weight.zero_()
        vib.mu.bias.copy_(mu_true)
        vib.logvar.weight.zero_()
        vib.logvar.bias.copy_(sigma2_true.log())
        z, mu, logvar = vib(torch.randn(20000, 128))
    assert torch.equal(mu[0], mu_true)
    torch.testing.assert_close(z.mean(0), mu_true, atol=0.06, rtol=0)
    torch.testing.assert_close(z.var(0), sigma2_true, rtol=0.05, atol=0)
    vib.eval()
    z, mu, _ = vib(torch.randn(3, 128))
    assert torch.equal(z, mu)


def test_deterministic_bottleneck_is_a_linear_map():
    mlp = DeterministicBottleneck(16)
    x = torch.randn(3, 128)
    torch.testing.assert_close(mlp(x), lin(mlp.fc, x))
    assert mlp.train()(x).shape == (3, 16) and torch.equal(mlp.train()(x), mlp.eval()(x))


def test_image_encoder_normalises_with_imagenet_statistics():
    enc = ImageEncoder(views=1, use_bbox=False).eval()
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    x = torch.rand(2, 3, 40, 56)
    with torch.no_grad():
        expected = F.relu(enc.fc2(F.relu(enc.fc1(enc.backbone((x - mean) / std)))))
        torch.testing.assert_close(enc(x), expected)
    assert "mean" not in enc.state_dict()  # constants, not weights: state dicts stay copyable


def test_siamese_equals_separate_resnets_with_the_same_weights():
    torch.manual_seed(0)
    shared = ImageEncoder(siamese=True).eval()
    separate = ImageEncoder(siamese=False).eval()
    state = shared.state_dict()
    state.update({f"backbone_right.{k}": v for k, v in shared.backbone.state_dict().items()})
    separate.load_state_dict(state)
    left, right, bbox = torch.rand(2, 3, 64, 48), torch.rand(2, 3, 64, 48), torch.rand(2, 8)
    with torch.no_grad():
        torch.testing.assert_close(shared(left, right, bbox), separate(left, right, bbox))
        # Left and right are not interchangeable: fc1 sees them in a fixed order.
        assert not torch.allclose(shared(left, right, bbox), shared(right, left, bbox))


def test_image_encoder_uses_the_box_vector():
    enc = ImageEncoder().eval()
    left, right = torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32)
    with torch.no_grad():
        assert not torch.allclose(enc(left, right, torch.rand(2, 8)), enc(left, right, torch.rand(2, 8)))


def test_depth_stem_keeps_resolution_and_follows_channels():
    assert DepthStem(5)(torch.rand(2, 5, 24, 40)).shape == (2, 3, 24, 40)
    assert DepthStem(3)(torch.rand(2, 3, 24, 40)).shape == (2, 3, 24, 40)
    assert DepthEncoder(4).eval()(torch.rand(2, 4, 64, 96)).shape == (2, 128)


@pytest.fixture
def pointnet():
    torch.manual_seed(0)
    return PointNetEncoder().eval()


def test_pointnet_ignores_padding_and_point_order(pointnet):
    g = torch.Generator().manual_seed(0)
    points = torch.rand(3, 10, 3, generator=g) * 20
    n = torch.tensor([10, 4, 1])
    out = pointnet(points, n)
    noisy = points.clone()
    noisy[1, 4:] = 1e3  # padding: never read
    noisy[2, 1:] = -5.0
    perm = torch.randperm(4, generator=g)
    noisy[1, :4] = points[1, perm]  # permutation of the real points
    torch.testing.assert_close(pointnet(noisy, n), out)
    assert not torch.allclose(pointnet(points, torch.tensor([10, 5, 1])), out)  # a 5th real point matters


def test_pointnet_empty_frustum_is_the_zero_feature(pointnet):
    out = pointnet(torch.rand(2, 6, 3), torch.tensor([0, 3]))
    torch.testing.assert_close(out[0], F.relu(pointnet.fc.bias))  # pooled feature = 0
    assert torch.isfinite(out).all()


def test_pointnet_rejects_non_positive_scale():
    with pytest.raises(ValueError, match="point_scale_m"):
        PointNetEncoder(point_scale_m=0.0)
