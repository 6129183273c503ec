"""dsttrain.nets: torchvision key tables, strict weight loading, shapes, heads, seeding.

The expected state-dict tables below are written from torchvision's published architectures
(``torchvision/models/mobilenetv2.py``: ``ConvNormActivation`` = Sequential(conv, BN, ReLU6),
``InvertedResidual.conv``, ``features.18`` 1×1 → 1280, ``classifier`` = Sequential(Dropout,
Linear); ``torchvision/models/resnet.py``: ``BasicBlock`` with ``downsample``), not from the
modules under test.  Parameter counts are the figures methods.md §1.3/§1.7 records from running
torchvision + Monodepth2's decoders.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from torch import Tensor

from dstdata.errors import (
    CorruptFileError,
    InvalidValueError,
    MissingFileError,
    ShapeError,
    WeightsError,
)
from dsttrain.nets import (
    DepthDecoder,
    DepthNet,
    MobileNetV2Encoder,
    PoseDecoder,
    PoseNet,
    ResNetEncoder,
    load_torchvision_weights,
)

Table = dict[str, tuple[int, ...]]
H, W = 64, 96


# ---------------------------------------------------------------- independent key tables


def _bn(t: Table, p: str, c: int) -> None:
    for k in ("weight", "bias", "running_mean", "running_var"):
        t[f"{p}.{k}"] = (c,)
    t[f"{p}.num_batches_tracked"] = ()


def _conv_bn(t: Table, p: str, cin: int, cout: int, k: int, groups: int = 1) -> None:
    t[f"{p}.0.weight"] = (cout, cin // groups, k, k)
    _bn(t, f"{p}.1", cout)


def tv_mobilenet_v2() -> Table:
    """torchvision ``mobilenet_v2()`` state dict: key → shape, in module order."""
    t: Table = {}
    _conv_bn(t, "features.0", 3, 32, 3)
    idx, cin = 1, 32
    for e, c, n, _s in ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2),
                        (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1)):
        for _ in range(n):
            p, j, hid = f"features.{idx}.conv", 0, cin * e
            if e != 1:
                _conv_bn(t, f"{p}.0", cin, hid, 1)
                j = 1
            _conv_bn(t, f"{p}.{j}", hid, hid, 3, groups=hid)
            t[f"{p}.{j + 1}.weight"] = (c, hid, 1, 1)
            _bn(t, f"{p}.{j + 2}", c)
            idx, cin = idx + 1, c
    _conv_bn(t, "features.18", 320, 1280, 1)
    t["classifier.1.weight"] = (1000, 1280)
    t["classifier.1.bias"] = (1000,)
    return t


def tv_resnet(blocks: tuple[int, ...] = (2, 2, 2, 2)) -> Table:
    """torchvision ``resnet18()`` (or 34 with (3, 4, 6, 3)) state dict: key → shape."""
    t: Table = {"conv1.weight": (64, 3, 7, 7)}
    _bn(t, "bn1", 64)
    cin = 64
    for li, (c, n) in enumerate(zip((64, 128, 256, 512), blocks, strict=True), start=1):
        for b in range(n):
            p = f"layer{li}.{b}"
            t[f"{p}.conv1.weight"] = (c, cin, 3, 3)
            _bn(t, f"{p}.bn1", c)
            t[f"{p}.conv2.weight"] = (c, c, 3, 3)
            _bn(t, f"{p}.bn2", c)
            if b == 0 and li > 1:
                t[f"{p}.downsample.0.weight"] = (c, cin, 1, 1)
                _bn(t, f"{p}.downsample.1", c)
            cin = c
    t["fc.weight"] = (1000, 512)
    t["fc.bias"] = (1000,)
    return t


def _shapes(module: torch.nn.Module) -> Table:
    return {k: tuple(v.shape) for k, v in module.state_dict().items()}


def _unused(t: Table, prefixes: tuple[str, ...]) -> list[str]:
    return sorted(k for k in t if k.startswith(prefixes))


def test_tables_match_torchvisions_published_counts_and_shapes() -> None:
    mb, rn = tv_mobilenet_v2(), tv_resnet()
    assert len(mb) == 314 and len(rn) == 122 and len(tv_resnet((3, 4, 6, 3))) == 218
    # spot values anyone can read off torchvision's printed models
    assert mb["features.1.conv.0.0.weight"] == (32, 1, 3, 3)
    assert mb["features.17.conv.2.weight"] == (320, 960, 1, 1)
    assert mb["features.18.0.weight"] == (1280, 320, 1, 1)
    assert rn["layer4.0.downsample.0.weight"] == (512, 256, 1, 1)
    n_params = sum(math.prod(s) for k, s in mb.items()
                   if not k.endswith(("running_mean", "running_var", "num_batches_tracked")))
    assert n_params == 3_504_872  # torchvision's documented mobilenet_v2 parameter count
    n_params = sum(math.prod(s) for k, s in rn.items()
                   if not k.endswith(("running_mean", "running_var", "num_batches_tracked")))
    assert n_params == 11_689_512  # torchvision's documented resnet18 parameter count


def test_mobilenet_keys_and_shapes_are_torchvisions_without_the_head() -> None:
    table = tv_mobilenet_v2()
    expected = {k: v for k, v in table.items() if not k.startswith(("features.18.", "classifier."))}
    got = _shapes(MobileNetV2Encoder())
    six = _shapes(MobileNetV2Encoder(num_input_images=2))
    assert list(got) == list(expected)  # same keys, same order
    assert got == expected
    assert len(got) == 314 - 8
    assert six == {**expected, "features.0.0.weight": (32, 6, 3, 3)}


@pytest.mark.parametrize(("layers", "blocks"), [(18, (2, 2, 2, 2)), (34, (3, 4, 6, 3))])
def test_resnet_keys_and_shapes_are_torchvisions_without_fc(layers: int,
                                                             blocks: tuple[int, ...]) -> None:
    expected = {k: v for k, v in tv_resnet(blocks).items() if not k.startswith("fc.")}
    got = _shapes(ResNetEncoder(layers))
    assert list(got) == list(expected) and got == expected
    if layers == 18:
        six = _shapes(ResNetEncoder(layers, 2))
        assert six == {**expected, "conv1.weight": (64, 6, 7, 7)}


def _count(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


def test_parameter_counts_equal_the_reference_figures() -> None:
    # methods.md §1.3/§1.7, "verified by running" torchvision + Monodepth2's decoders
    mb, rn = DepthNet("mobilenetv2"), DepthNet("resnet18")
    pose_m, pose_r = PoseNet("mobilenetv2"), PoseNet("resnet18")
    head2_320 = PoseDecoder((16, 24, 32, 96, 320), 1, 2)
    assert round(_count(mb.encoder) / 1e6, 3) == 1.812
    assert round(_count(mb.decoder) / 1e6, 3) == 2.194
    assert round(_count(mb) / 1e6, 3) == 4.006
    assert round(_count(rn) / 1e6, 2) == 14.33
    # Monodepth2 builds its pose head for 2 frames (only the first is used); ours predicts 1
    assert round(_count(head2_320) / 1e6, 3) == 1.265
    assert round((_count(pose_m.encoder) + _count(head2_320)) / 1e6, 3) == 3.078
    assert _count(pose_m.decoder) == _count(head2_320) - 6 * 257  # 6 outputs of 256+1 fewer
    assert round(_count(pose_r) / 1e6, 2) == 12.50


# ---------------------------------------------------------------- weights files


def _tv_state(table: Table, seed: int) -> dict[str, Tensor]:
    """A torchvision-format state dict with random values (counters random integers)."""
    g = torch.Generator().manual_seed(seed)
    return {k: (torch.randint(0, 1000, (), generator=g) if k.endswith("num_batches_tracked")
                else torch.randn(s, generator=g)) for k, s in table.items()}


TvFiles = dict[str, tuple[Path, dict[str, Tensor]]]


@pytest.fixture(scope="module")
def tv(tmp_path_factory: pytest.TempPathFactory) -> TvFiles:
    """torchvision-format files (``torch.save`` of a plain state dict), one per architecture."""
    root = tmp_path_factory.mktemp("tv")
    out: TvFiles = {}
    for seed, (arch, table) in enumerate((("mobilenet_v2", tv_mobilenet_v2()),
                                          ("resnet18", tv_resnet()))):
        sd = _tv_state(table, seed)
        torch.save(sd, root / f"{arch}.pth")
        out[arch] = (root / f"{arch}.pth", sd)
    return out


def _save_variant(tmp_path: Path, sd: dict[str, Tensor], name: str) -> Path:
    torch.save(sd, tmp_path / name)
    return tmp_path / name


def test_mobilenet_file_loads_bit_equal_and_skips_exactly_the_head(tv: TvFiles) -> None:
    path, sd = tv["mobilenet_v2"]
    enc = MobileNetV2Encoder()
    skipped = load_torchvision_weights(enc, path, arch="mobilenet_v2")
    assert skipped == _unused(tv_mobilenet_v2(), ("features.18.", "classifier."))
    assert len(skipped) == 8
    got = enc.state_dict()
    assert set(got) == set(sd) - set(skipped)
    for k, v in got.items():
        assert v.dtype == sd[k].dtype and torch.equal(v, sd[k]), k
    # the constructor path loads the same
    enc2 = MobileNetV2Encoder(path)
    assert all(torch.equal(v, got[k]) for k, v in enc2.state_dict().items())


def test_resnet_file_loads_bit_equal_and_skips_exactly_fc(tv: TvFiles) -> None:
    path, sd = tv["resnet18"]
    enc = ResNetEncoder(18)
    assert load_torchvision_weights(enc, path, arch="resnet18") == ["fc.bias", "fc.weight"]
    for k, v in enc.state_dict().items():
        assert v.dtype == sd[k].dtype and torch.equal(v, sd[k]), k


def test_six_channel_first_conv_is_cat_w_w_over_2(tv: TvFiles) -> None:
    for enc, arch, key in (("resnet18", "resnet18", "conv1.weight"),
                           ("mobilenetv2", "mobilenet_v2", "features.0.0.weight")):
        path, sd = tv[arch]
        three = DepthNet(enc, path).encoder.state_dict()[key]
        pose = PoseNet(enc, path).encoder.state_dict()
        six = pose[key]
        assert torch.equal(three, sd[key])
        assert six.shape[1] == 6
        assert torch.equal(six, torch.cat([three, three], dim=1) / 2)
        assert torch.allclose(six[:, :3] + six[:, 3:], three)  # same response to I_a = I_b
        for k, v in pose.items():  # every other key loaded unchanged
            if k != key:
                assert torch.equal(v, sd[k]), k


def test_a_renamed_key_is_refused_naming_it_and_nothing_loads(tv: TvFiles,
                                                              tmp_path: Path) -> None:
    _, sd = tv["mobilenet_v2"]
    bad = dict(sd)
    bad["features.3.conv.1.0.weightX"] = bad.pop("features.3.conv.1.0.weight")
    path = _save_variant(tmp_path, bad, "renamed.pth")
    enc = MobileNetV2Encoder()
    before = {k: v.clone() for k, v in enc.state_dict().items()}
    with pytest.raises(WeightsError) as e:
        load_torchvision_weights(enc, path, arch="mobilenet_v2")
    msg = str(e.value)
    assert "'features.3.conv.1.0.weight'" in msg and "'features.3.conv.1.0.weightX'" in msg
    assert "renamed.pth" in msg
    assert all(torch.equal(v, before[k]) for k, v in enc.state_dict().items())
    # a key dropped from the file, or an extra one outside the skipped prefixes, is refused too
    dropped = {k: v for k, v in sd.items() if k != "features.9.conv.3.bias"}
    with pytest.raises(WeightsError, match=re.escape("lacks 'features.9.conv.3.bias'")):
        load_torchvision_weights(enc, _save_variant(tmp_path, dropped, "d.pth"),
                                 arch="mobilenet_v2")
    extra = {**sd, "features.19.0.weight": torch.zeros(1)}
    with pytest.raises(WeightsError, match=re.escape("does not: 'features.19.0.weight'")):
        load_torchvision_weights(enc, _save_variant(tmp_path, extra, "e.pth"),
                                 arch="mobilenet_v2")
    ddp = {f"module.{k}": v for k, v in sd.items()}
    with pytest.raises(WeightsError, match="strip that prefix"):
        load_torchvision_weights(enc, _save_variant(tmp_path, ddp, "ddp.pth"),
                                 arch="mobilenet_v2")
    assert all(torch.equal(v, before[k]) for k, v in enc.state_dict().items())


def test_shape_mismatch_and_wrong_arch_are_refused(tv: TvFiles, tmp_path: Path) -> None:
    _, sd = tv["mobilenet_v2"]
    bad = {**sd, "features.5.conv.1.0.weight": torch.zeros(192, 1, 5, 5)}
    enc = MobileNetV2Encoder()
    with pytest.raises(WeightsError, match=r"'features\.5\.conv\.1\.0\.weight'.*\(192, 1, 5, 5\)"):
        load_torchvision_weights(enc, _save_variant(tmp_path, bad, "s.pth"), arch="mobilenet_v2")
    # a 3-channel first conv that is not a widenable kernel (other size) is a mismatch too
    bad = {**sd, "features.0.0.weight": torch.zeros(32, 3, 5, 5)}
    with pytest.raises(WeightsError, match=r"'features\.0\.0\.weight'"):
        load_torchvision_weights(MobileNetV2Encoder(num_input_images=2),
                                 _save_variant(tmp_path, bad, "c.pth"), arch="mobilenet_v2")
    # a resnet file into a MobileNetV2 encoder, and a mismatched arch
    r_path, _ = tv["resnet18"]
    with pytest.raises(WeightsError, match="does not fit mobilenet_v2"):
        load_torchvision_weights(enc, r_path, arch="mobilenet_v2")
    with pytest.raises(WeightsError, match="arch='resnet18' does not fit"):
        load_torchvision_weights(enc, r_path, arch="resnet18")
    with pytest.raises(InvalidValueError, match="arch='vgg16'"):
        load_torchvision_weights(enc, r_path, arch="vgg16")  # type: ignore[arg-type]


def test_missing_unreadable_and_non_state_dict_files(tmp_path: Path) -> None:
    enc = MobileNetV2Encoder()
    with pytest.raises(MissingFileError, match=r"nope\.pth"):
        load_torchvision_weights(enc, tmp_path / "nope.pth", arch="mobilenet_v2")
    (tmp_path / "junk.pth").write_bytes(b"not a torch file")
    with pytest.raises(CorruptFileError, match=r"junk\.pth"):
        load_torchvision_weights(enc, tmp_path / "junk.pth", arch="mobilenet_v2")
    torch.save([torch.zeros(1)], tmp_path / "list.pth")
    with pytest.raises(WeightsError, match="not a state dict"):
        load_torchvision_weights(enc, tmp_path / "list.pth", arch="mobilenet_v2")
    torch.save({"state_dict": {"conv1.weight": torch.zeros(1)}}, tmp_path / "ckpt.pth")
    with pytest.raises(WeightsError, match="training checkpoint"):
        load_torchvision_weights(enc, tmp_path / "ckpt.pth", arch="mobilenet_v2")
    with pytest.raises(MissingFileError, match=r"nope\.pth"):  # through the constructor too
        PoseNet("mobilenetv2", tmp_path / "nope.pth")


def test_old_files_without_bn_counters_load(tv: TvFiles, tmp_path: Path) -> None:
    _, sd = tv["mobilenet_v2"]
    old = {k: v for k, v in sd.items() if not k.endswith("num_batches_tracked")}
    enc = MobileNetV2Encoder()
    load_torchvision_weights(enc, _save_variant(tmp_path, old, "old.pth"), arch="mobilenet_v2")
    for k, v in enc.state_dict().items():
        assert torch.equal(v, old[k]) if k in old else int(v) == 0, k


# ---------------------------------------------------------------- forward


def _mobilenet_reference(sd: dict[str, Tensor], x: Tensor) -> list[Tensor]:
    """An independent functional MobileNetV2 (eval-mode BN) from torchvision's description."""
    def cbn(x: Tensor, p: str, stride: int = 1, groups: int = 1) -> Tensor:  # conv, BN, ReLU6
        w = sd[f"{p}.0.weight"]
        y = F.conv2d(x, w, stride=stride, padding=w.shape[-1] // 2, groups=groups)
        return _bn_eval(y, sd, f"{p}.1").clamp(0, 6)

    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    x = cbn((x - mean) / std, "features.0", stride=2)
    outs, idx, cin = [], 1, 32
    for e, c, n, s in ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2),
                       (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1)):
        for i in range(n):
            stride, p, hid = (s if i == 0 else 1), f"features.{idx}.conv", cin * e
            y, j = x, 0
            if e != 1:
                y, j = cbn(y, f"{p}.0"), 1
            y = cbn(y, f"{p}.{j}", stride=stride, groups=hid)
            y = F.conv2d(y, sd[f"{p}.{j + 1}.weight"])
            y = _bn_eval(y, sd, f"{p}.{j + 2}")
            x = x + y if (stride == 1 and cin == c) else y
            if idx in (1, 3, 6, 13, 17):
                outs.append(x)
            idx, cin = idx + 1, c
    return outs


def _bn_eval(y: Tensor, sd: dict[str, Tensor], p: str) -> Tensor:
    return F.batch_norm(y, sd[f"{p}.running_mean"], sd[f"{p}.running_var"], sd[f"{p}.weight"],
                        sd[f"{p}.bias"], training=False, eps=1e-5)


def _resnet_reference(sd: dict[str, Tensor], x: Tensor) -> list[Tensor]:
    """An independent functional ResNet-18 (eval-mode BN), Monodepth2's normalisation/taps."""
    x = (x - 0.45) / 0.225
    f = [F.relu(_bn_eval(F.conv2d(x, sd["conv1.weight"], stride=2, padding=3), sd, "bn1"))]
    x = F.max_pool2d(f[0], 3, 2, 1)
    for li in range(1, 5):
        for b in range(2):
            p = f"layer{li}.{b}"
            stride = 2 if (li > 1 and b == 0) else 1
            y = F.relu(_bn_eval(F.conv2d(x, sd[f"{p}.conv1.weight"], stride=stride, padding=1),
                           sd, f"{p}.bn1"))
            y = _bn_eval(F.conv2d(y, sd[f"{p}.conv2.weight"], padding=1), sd, f"{p}.bn2")
            if f"{p}.downsample.0.weight" in sd:
                x = _bn_eval(F.conv2d(x, sd[f"{p}.downsample.0.weight"], stride=stride), sd,
                        f"{p}.downsample.1")
            x = F.relu(y + x)
        f.append(x)
    return f


def test_mobilenet_forward_equals_an_independent_functional_model() -> None:
    g = torch.Generator().manual_seed(4)
    table = tv_mobilenet_v2()
    sd = {k: (torch.rand(s, generator=g) + 0.5 if k.endswith("running_var")
              else torch.randn(s, generator=g) * (0.1 if k.endswith("bias") else 0.3))
          for k, s in table.items()
          if not k.endswith("num_batches_tracked") and not k.startswith(("features.18.", "cl"))}
    enc = MobileNetV2Encoder()
    enc.load_state_dict(sd, strict=False)  # everything but the BN step counters
    enc.eval()
    x = torch.rand(1, 3, H, W, generator=g)
    with torch.no_grad():
        got, ref = enc(x), _mobilenet_reference(sd, x)
    assert [tuple(t.shape) for t in got] == [
        (1, c, H // 2**k, W // 2**k) for k, c in zip(range(1, 6), (16, 24, 32, 96, 320),
                                                    strict=True)]
    for a, b in zip(got, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4 * float(b.abs().max()))


def test_resnet_forward_equals_an_independent_functional_model() -> None:
    torch.manual_seed(5)
    enc = ResNetEncoder(18)
    with torch.no_grad():  # non-trivial BN statistics and affine terms
        for m in enc.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                assert m.running_mean is not None and m.running_var is not None
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 1.5)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    enc.eval()
    x = torch.rand(1, 3, H, W)
    with torch.no_grad():
        got, ref = enc(x), _resnet_reference(enc.state_dict(), x)
    assert [tuple(t.shape) for t in got] == [
        (1, c, H // 2**k, W // 2**k) for k, c in zip(range(1, 6), (64, 64, 128, 256, 512),
                                                    strict=True)]
    for a, b in zip(got, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4 * float(b.abs().max()))


@pytest.mark.parametrize("encoder", ["mobilenetv2", "resnet18"])
def test_depth_net_outputs_four_scales_strictly_inside_0_1(encoder: str) -> None:
    torch.manual_seed(0)
    net = DepthNet(encoder)
    x = torch.rand(2, 3, H, W)
    out = net(x)
    assert [tuple(d.shape) for d in out] == [(2, 1, H // 2**s, W // 2**s) for s in range(4)]
    for d in out:
        assert d.dtype == torch.float32 and bool((d > 0).all()) and bool((d < 1).all())
    enc_out = net.encoder(x)
    assert [t.shape[1] for t in enc_out] == list(net.encoder.num_ch_enc)
    assert [t.shape[-1] for t in enc_out] == [W // 2**k for k in range(1, 6)]


def _head(dec: DepthDecoder, s: int) -> torch.nn.Conv2d:
    conv = dec.heads[str(s)][1]  # ReflectionPad2d, Conv2d
    assert isinstance(conv, torch.nn.Conv2d)
    return conv


def test_depth_head_is_a_plain_sigmoid_not_an_inverse_or_rescaled_depth() -> None:
    dec = DepthDecoder((16, 24, 32, 96, 320))
    feats = [torch.rand(1, c, 2 * 2**(4 - k), 3 * 2**(4 - k))
             for k, c in enumerate((16, 24, 32, 96, 320))]
    with torch.no_grad():
        for s, b in zip(range(4), (-2.0, 0.0, 1.5, 3.0), strict=True):
            conv = _head(dec, s)
            assert conv.bias is not None
            conv.weight.zero_()
            conv.bias.fill_(b)
        out = dec(feats)
    for d, b in zip(out, (-2.0, 0.0, 1.5, 3.0), strict=True):
        torch.testing.assert_close(d, torch.full_like(d, 1 / (1 + math.exp(-b))))
    # a subset of scales, in the order asked
    sub = DepthDecoder((16, 24, 32, 96, 320), scales=(2, 0))(feats)
    assert [tuple(d.shape[-2:]) for d in sub] == [(16, 24), (64, 96)]


@pytest.mark.parametrize("encoder", ["resnet18", "mobilenetv2"])
def test_pose_net_shapes_and_the_0_01_scaling(encoder: str) -> None:
    torch.manual_seed(0)
    net = PoseNet(encoder)
    a, b = torch.rand(2, 3, H, W), torch.rand(2, 3, H, W)
    aa, tt = net(a, b)
    assert aa.shape == (2, 3) and tt.shape == (2, 3)
    with torch.no_grad():
        net.decoder.pose2.weight.zero_()
        assert net.decoder.pose2.bias is not None
        net.decoder.pose2.bias.copy_(torch.tensor([1.0, -2.0, 3.0, 4.0, -5.0, 6.0]))
        aa, tt = net(a, b)
    torch.testing.assert_close(aa, torch.tensor([[0.01, -0.02, 0.03]] * 2))
    torch.testing.assert_close(tt, torch.tensor([[0.04, -0.05, 0.06]] * 2))
    # the ×0.01 applies to the spatial mean of the last conv: recompute it by hand (train-mode
    # BN: with torchvision's init an untrained MobileNetV2 in eval mode is nearly constant)
    net2 = PoseNet(encoder)
    with torch.no_grad():
        aa, tt = net2(a, b)
        feats = net2.encoder(torch.cat([a, b], 1))
        d = net2.decoder
        x = d.relu(d.pose1(d.relu(d.pose0(d.relu(d.squeeze(feats[-1]))))))
        ref = 0.01 * d.pose2(x).mean(dim=(2, 3))
    torch.testing.assert_close(torch.cat([aa, tt], 1), ref)
    # the pair order matters (frames are stacked on channels, not averaged)
    with torch.no_grad():
        assert not torch.allclose(net2(b, a)[1], tt)


def test_bad_shapes_and_names_are_clear_errors() -> None:
    net = DepthNet("resnet18")
    with pytest.raises(ShapeError, match="multiples of 32"):
        net(torch.rand(1, 3, 65, 96))
    with pytest.raises(ShapeError, match=r"expected \(B, 3, H, W\)"):
        net(torch.rand(1, 4, 64, 96))
    with pytest.raises(InvalidValueError, match="'vgg'"):
        DepthNet("vgg")
    with pytest.raises(InvalidValueError, match="'vgg'"):
        PoseNet("vgg")
    with pytest.raises(InvalidValueError, match="differ in shape"):
        PoseNet()(torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 64))
    with pytest.raises(InvalidValueError, match="scales"):
        DepthDecoder((16, 24, 32, 96, 320), scales=(0, 4))


def test_gradients_reach_every_parameter() -> None:
    torch.manual_seed(0)
    depth, pose = DepthNet("mobilenetv2"), PoseNet("resnet18")
    x, y = torch.rand(2, 3, H, W), torch.rand(2, 3, H, W)
    aa, tt = pose(x, y)
    loss = sum(d.mean() for d in depth(x)) + aa.sum() + tt.sum()
    assert isinstance(loss, Tensor)
    loss.backward()
    for name, net in (("depth", depth), ("pose", pose)):
        for k, p in net.named_parameters():
            assert p.grad is not None and bool(torch.isfinite(p.grad).all()), f"{name} {k}"
            assert float(p.grad.abs().sum()) > 0, f"{name} {k} got a zero gradient"


def test_same_seed_same_net_and_outputs() -> None:
    def build(seed: int) -> tuple[DepthNet, PoseNet]:
        torch.manual_seed(seed)
        return DepthNet("mobilenetv2"), PoseNet("mobilenetv2")

    (d1, p1), (d2, p2), (d3, _) = build(7), build(7), build(8)
    for a, b in ((d1, d2), (p1, p2)):
        sa, sb = a.state_dict(), b.state_dict()
        assert list(sa) == list(sb) and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not torch.equal(_head(d1.decoder, 0).weight, _head(d3.decoder, 0).weight)
    x = torch.rand(1, 3, H, W)
    with torch.no_grad():
        assert all(torch.equal(u, v) for u, v in zip(d1.eval()(x), d2.eval()(x), strict=True))


def test_normalisation_buffers_follow_the_device_but_stay_out_of_the_state_dict() -> None:
    enc = MobileNetV2Encoder(num_input_images=2)
    assert not any("normalise" in k for k in enc.state_dict())
    assert enc.normalise.mean.shape == (1, 6, 1, 1)
    torch.testing.assert_close(enc.normalise.mean.flatten()[3:],
                               torch.tensor([0.485, 0.456, 0.406]))
    r = ResNetEncoder()
    x = torch.full((1, 3, 32, 32), 0.45)
    assert float(r.normalise(x).abs().max()) < 1e-6  # Monodepth2's (x − 0.45)/0.225


@pytest.mark.slow
def test_compiles_as_one_graph() -> None:
    torch.manual_seed(0)
    net = DepthNet("mobilenetv2").eval()
    x = torch.rand(1, 3, H, W)
    compiled = torch.compile(net, fullgraph=True, backend="eager")
    with torch.no_grad():
        for u, v in zip(compiled(x), net(x), strict=True):
            assert torch.equal(u, v)
