"""pretrained: None | "imagenet" | PATH for the ResNet18s. Nothing here touches the network."""

import urllib.error

import pytest
import torch
from torchvision.models import resnet18

from prinet.models import build_model
from prinet.models.backbone import imagenet_cache_file, resnet18_backbone
from prinet.profiles import model_profile

IMAGENET_FILE = "resnet18-f37072fd.pth"


@pytest.fixture
def offline_hub(tmp_path, monkeypatch):
    """An empty torch hub cache, and a download function that fails like an offline machine."""
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    calls = []

    def refuse(url, dst, *args, **kwargs):
        calls.append(url)
        raise urllib.error.URLError("network is unreachable")

    monkeypatch.setattr(torch.hub, "download_url_to_file", refuse)
    return calls


@pytest.fixture
def reference_state():
    torch.manual_seed(7)
    return resnet18().state_dict()  # torchvision layout, fc included


def test_random_init_any_input_size():
    net = resnet18_backbone(None)
    assert net(torch.rand(2, 3, 48, 80)).shape == (2, 512)


def test_imagenet_offline_names_the_file_to_place(offline_hub, tmp_path):
    expected = tmp_path / "torch" / "hub" / "checkpoints" / IMAGENET_FILE
    assert imagenet_cache_file() == expected
    with pytest.raises(ValueError, match="place that file at") as info:
        resnet18_backbone("imagenet")
    assert str(expected) in str(info.value) and "download.pytorch.org" in str(info.value)
    assert offline_hub == [f"https://download.pytorch.org/models/{IMAGENET_FILE}"]
    assert not expected.exists()


def test_imagenet_from_hub_cache_without_download(offline_hub, reference_state):
    path = imagenet_cache_file()
    path.parent.mkdir(parents=True)
    torch.save(reference_state, path)
    net = resnet18_backbone("imagenet")
    assert offline_hub == []  # read from the cache, no download attempted
    torch.testing.assert_close(
        net.layer4[1].bn2.weight, reference_state["layer4.1.bn2.weight"], rtol=0, atol=0
    )
    torch.testing.assert_close(net.conv1.weight, reference_state["conv1.weight"], rtol=0, atol=0)


def test_path_loads_into_every_resnet_of_a_model(tmp_path, reference_state):
    path = tmp_path / "rn18.pt"
    torch.save(reference_state, path)
    model = build_model("prinet", model_profile("quick", pretrained=str(path), siamese=False))
    for backbone in (
        model.image_encoder.backbone,
        model.image_encoder.backbone_right,
        model.depth_encoder.backbone,
    ):
        assert torch.equal(
            backbone.layer2[0].downsample[0].weight, reference_state["layer2.0.downsample.0.weight"]
        )
        assert torch.equal(backbone.bn1.running_var, reference_state["bn1.running_var"])


def test_path_errors_name_the_file(tmp_path, reference_state):
    with pytest.raises(ValueError, match="no such weights file .*missing.pt"):
        resnet18_backbone(str(tmp_path / "missing.pt"))
    wrong_keys = tmp_path / "wrong_keys.pt"
    torch.save({"encoder.weight": torch.zeros(3)}, wrong_keys)
    with pytest.raises(ValueError, match="wrong_keys.pt is not a torchvision ResNet18"):
        resnet18_backbone(str(wrong_keys))
    wrong_shape = tmp_path / "wrong_shape.pt"
    torch.save({**reference_state, "conv1.weight": torch.zeros(64, 5, 7, 7)}, wrong_shape)
    with pytest.raises(ValueError, match="wrong_shape.pt does not fit ResNet18"):
        resnet18_backbone(str(wrong_shape))
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="garbage.pt is not a loadable"):
        resnet18_backbone(str(garbage))


class _Payload:
    def __reduce__(self):
        return (print, ("code ran",))


def test_path_refuses_pickled_code(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"conv1.weight": _Payload()}, path)
    with pytest.raises(ValueError, match="evil.pt is not a loadable"):
        resnet18_backbone(str(path))
