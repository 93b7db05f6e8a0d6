"""Every registered variant, at the quick profile: shapes, finiteness, gradients, determinism, KL, split."""

import dataclasses

import pytest
import torch

from prinet.models import Batch, Latent, build_model, example_batch, kl_divergence, list_models
from prinet.profiles import model_profile

# The quick profile at smaller, non-square sizes (H != W, crops != depth) so an axis swap would show.
CFG = model_profile("quick", crop_hw=(32, 48), depth_hw=(48, 32))
B = 2
VIB_VARIANTS = {"prinet", "prinet_gated", "prinet_pointnet"}
# Modules trained only by an auxiliary loss of eq. (12): the output does not depend on them, or (prinet_gated's
# base) reads them detached.
# The heads the output does not reach: a gated base (prinet_gated; every PRINet under the default gated_base)
# reads both branch estimates detached, so only their own auxiliary terms train them.
AUX_ONLY = {
    "prinet": ("image_head.", "depth_head."),
    "prinet_gated": ("image_head.", "depth_head."),
    "prinet_mlp": ("image_head.", "depth_head."),
    # the switch (empty_fallback) answers y^l where the view holds a point, so the output reads the PointNet only
    # on the empty view, whose pooled feature is zero: its bias alone reaches the output
    "prinet_pointnet": ("image_head.", "depth_head.", "point_encoder.point_mlp.", "point_encoder.fc.weight"),
    "simple_concat": ("image_head.", "depth_head."),
}
EXPECTED_LATENT = {
    "prinet": 32,
    "prinet_gated": 32,
    "prinet_mlp": 32,
    "prinet_pointnet": 32,
    "simple_concat": 256,
    "depth_only": 128 + 5,  # x^l and the channel means its depth prior reads (depth_prior)
}


@pytest.fixture(scope="module", params=list_models())
def model(request):
    torch.manual_seed(0)
    return build_model(request.param, CFG)


@pytest.fixture(scope="module")
def batch():
    """Two samples, the second with an empty depth view: under ``empty_fallback`` (the quick profile's) PRI-Net
    answers y^l on the first and y^c plus its residual on the second, so both paths are exercised."""
    full = example_batch(CFG, batch_size=B, seed=0)
    return dataclasses.replace(full, n_points=torch.tensor([full.n_points[0].item(), 0]))


def training_loss(latent: Latent, y: torch.Tensor) -> torch.Tensor:
    """Every term the trainer may use: L_fusion + L_img + L_depth + KL (weights irrelevant here)."""
    terms = [y, latent.y_img, latent.y_depth]
    loss = sum(t.square().sum() for t in terms if t is not None)
    return loss + (latent.kl.sum() if latent.kl is not None else 0.0)


def test_registry_lists_all_paper_variants():
    assert list_models() == sorted(
        [
            "prinet",
            "prinet_gated",
            "prinet_mlp",
            "prinet_pointnet",
            "image_only",
            "image_only_roi",
            "image_only_masked_full",
            "depth_only",
            "simple_concat",
        ]
    )


def test_output_and_latent_shapes(model, batch):
    model.train()
    latent = model.encode(batch)
    y = model.regress(latent)
    assert y.shape == (B, 3) and y.dtype == torch.float32
    assert torch.isfinite(y).all()
    assert model.latent_dim == EXPECTED_LATENT.get(model.cfg.variant, 128)
    assert latent.z.shape == (B, model.latent_dim)
    if model.cfg.variant == "depth_only":
        assert latent.y_img is None
    else:
        assert latent.y_img.shape == (B, 3) and torch.isfinite(latent.y_img).all()
    if latent.y_depth is not None:
        assert latent.y_depth.shape == (B, 3)


def test_every_parameter_receives_a_gradient(model, batch):
    model.train()
    torch.manual_seed(1)
    model.zero_grad(set_to_none=True)
    latent = model.encode(batch)
    training_loss(latent, model.regress(latent)).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_output_alone_reaches_all_but_auxiliary_heads(model, batch):
    model.train()
    torch.manual_seed(2)
    model.zero_grad(set_to_none=True)
    model(batch).sum().backward()
    untouched = {n for n, p in model.named_parameters() if p.grad is None or p.grad.abs().sum() == 0}
    aux = AUX_ONLY.get(model.cfg.variant, ())
    assert untouched == {n for n, _ in model.named_parameters() if n.startswith(aux)}


def test_eval_mode_is_deterministic(model, batch):
    model.eval()
    with torch.no_grad():
        torch.manual_seed(3)
        a = model(batch)
        torch.manual_seed(4)  # a different global RNG state must not matter in eval
        b = model(batch)
    assert torch.equal(a, b)


def test_regress_needs_only_z_y_img_and_the_empty_flag(model, batch):
    """The server-side contract: a Latent stripped to (z, y_img = the base estimate, the wire's empty flag)
    regresses to the same output."""
    model.eval()
    with torch.no_grad():
        full = model.encode(batch)
        y = model.regress(full)
        base = None if full.base is None else full.base.clone()
        y_wire = model.regress(Latent(z=full.z.clone(), y_img=base, seen=batch.n_points > 0))
    assert torch.equal(y, y_wire)


@pytest.mark.parametrize(("bias", "branch"), [(-50.0, "y_img"), (50.0, "y_depth"), (0.0, None)])
def test_gated_base_mixes_the_branch_estimates(bias, branch, batch):
    model = build_model("prinet_gated", CFG).eval()
    with torch.no_grad():
        model.base_gate.weight.zero_()
        model.base_gate.bias.fill_(bias)
        latent = model.encode(batch)
        expected = (latent.y_img + latent.y_depth) / 2 if branch is None else getattr(latent, branch)
        torch.testing.assert_close(latent.base, expected)
        torch.testing.assert_close(model.regress(latent), latent.base + model.regressor.residual(latent.z))
    assert not torch.allclose(latent.y_img, latent.y_depth)  # the two cases differ


def test_kl_fields(model, batch):
    model.train()
    latent = model.encode(batch)
    if model.cfg.variant not in VIB_VARIANTS:
        assert latent.kl is None and latent.mu is None and latent.logvar is None
        return
    assert latent.kl.shape == (B,)
    assert (latent.kl >= 0).all()
    torch.testing.assert_close(latent.kl, kl_divergence(latent.mu, latent.logvar))
    assert not torch.equal(latent.z, latent.mu)  # a reparameterised sample while training
    model.eval()
    with torch.no_grad():
        latent = model.encode(batch)
    assert torch.equal(latent.z, latent.mu)  # z = mu at inference


@pytest.mark.parametrize("name", sorted(VIB_VARIANTS))
def test_kl_is_zero_when_posterior_is_prior(name, batch):
    model = build_model(name, CFG).train()
    with torch.no_grad():
        for p in model.bottleneck.parameters():
            p.zero_()  # mu = 0, log sigma^2 = 0 for every input
    latent = model.encode(batch)
    assert torch.equal(latent.mu, torch.zeros(B, 32)) and torch.equal(latent.logvar, torch.zeros(B, 32))
    assert torch.equal(latent.kl, torch.zeros(B))


def test_reads_only_its_input_fields(model, batch):
    only = Batch(**{name: getattr(batch, name) for name in model.input_fields})
    model.eval()
    with torch.no_grad():
        assert torch.equal(model(only), model(batch))


def test_missing_input_field_is_named(model, batch):
    for name in model.input_fields:
        fields = {f.name: getattr(batch, f.name) for f in dataclasses.fields(batch)}
        fields[name] = None
        if name == "n_points":  # points without their count is refused by Batch itself
            fields["points"] = None
        missing = "points" if name == "n_points" and "points" in model.input_fields else name
        with pytest.raises(ValueError, match=f"Batch.{missing} is None"):
            model(Batch(**fields))


def test_parameter_groups_partition_the_parameters(model):
    groups = model.parameter_groups()
    ids = [id(p) for g in groups.values() for p in g]
    assert len(ids) == len(set(ids)) == len(list(model.parameters()))
    encoder = {
        id(p) for n, p in model.named_parameters() if n.startswith(("image_encoder.", "depth_encoder."))
    }
    assert {id(p) for p in groups["encoder"]} == encoder
    assert encoder  # every variant has a ResNet-based encoder


class _Edge(torch.nn.Module):
    """What an edge export wraps: tensors in, (z, y_img) out, the Batch built inside the graph."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, *inputs):
        latent = self.model.encode(Batch(**dict(zip(self.model.input_fields, inputs))))
        return latent.z, latent.y_img


@pytest.mark.parametrize("name", ["prinet", "prinet_pointnet"])
def test_encode_exports_as_one_graph(name, batch):
    """torch.export captures encode whole (Batch checks included) and the graph matches eager on new inputs."""
    model = build_model(name, CFG).eval()
    inputs = tuple(getattr(batch, f) for f in model.input_fields)
    graph = torch.export.export(_Edge(model).eval(), inputs).module()
    other = example_batch(CFG, batch_size=B, seed=5)
    z, y_img = graph(*(getattr(other, f) for f in model.input_fields))
    with torch.no_grad():
        latent = model.encode(other)
    torch.testing.assert_close(z, latent.z, rtol=0, atol=0)
    torch.testing.assert_close(y_img, latent.y_img, rtol=0, atol=0)
