"""The int8 tower (models/quantized.py): against a float64 fake-quantization reference, the float tower, the wiring."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from stereo_lightning.errors import InputError
from stereo_lightning.models import MCCNNAccurate, MCCNNFast
from stereo_lightning.models.layers import l2_normalize
from stereo_lightning.models.quantized import (
    CALIBRATION_ENV,
    PRECISION_ENV,
    SHIPPED_CALIBRATIONS,
    TowerCalibration,
    build_int8_tower,
    calibrate_tower,
    int8_tower,
    weights_digest,
)

pytestmark = pytest.mark.skipif("x86" not in torch.backends.quantized.supported_engines,
                                reason="this torch build has no x86 quantized engine")


def _net(layers: int, features: int = 16, seed: int = 0) -> MCCNNFast:
    torch.manual_seed(seed)
    return MCCNNFast(in_channels=1, num_layers=layers, num_features=features).eval()


def _images(n: int, seed: int = 1, size: tuple[int, int] = (24, 40)) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(1, 1, *size, generator=g) for _ in range(n)]


def _fake_quant(x: torch.Tensor, scale: float, zero: int, lo: int = 0, hi: int = 255) -> torch.Tensor:
    return ((x / scale).round() + zero).clamp(lo, hi)


def test_one_quantized_layer_matches_the_integer_reference() -> None:
    """Float first conv + ReLU, quint8, one qint8 per-channel conv: the float64 integer arithmetic within 1 step."""
    net = _net(2)
    calib = calibrate_tower(net, _images(3))
    tower = build_int8_tower(net, calib)
    x = _images(1, seed=5)[0]
    with torch.inference_mode():
        got = tower(x).double()
        c0, c1 = net.convs[0], net.convs[1]
        a = torch.relu(F.conv2d(x, c0.weight, c0.bias, padding=1)).double()
        qa = _fake_quant(a, calib.scales[0], calib.zero_points[0])
        w = c1.weight.double()
        w_scale = w.abs().amax(dim=(1, 2, 3)) / 127.5
        qw = (w / w_scale[:, None, None, None]).round().clamp(-128, 127)
        acc = F.conv2d(qa - calib.zero_points[0], qw, padding=1)  # exact integers in float64
        real = acc * (calib.scales[0] * w_scale)[None, :, None, None] + c1.bias.double()[None, :, None, None]
        want = (_fake_quant(real, calib.scales[1], calib.zero_points[1]) - calib.zero_points[1]) * calib.scales[1]
    steps = ((got - want).abs() / calib.scales[1]).round()
    assert steps.max().item() <= 1
    assert (steps == 0).double().mean().item() > 0.99
    # and it is a quantization: the float conv itself is further away than the integer reference
    with torch.inference_mode():
        exact = net.describe(x, same_padding=True).double()
    assert (got - exact).abs().mean() > 10 * (got - want).abs().mean()


def test_int8_descriptors_close_to_the_float_tower() -> None:
    net = _net(4)
    tower = build_int8_tower(net, calibrate_tower(net, _images(4)))
    x = _images(1, seed=9)[0]
    with torch.inference_mode():
        ref = l2_normalize(net.describe(x.contiguous(memory_format=torch.channels_last), same_padding=True))
        got = l2_normalize(tower(x))
    assert got.dtype == torch.float32 and got.is_contiguous(memory_format=torch.channels_last)
    cos = (ref * got).sum(1)
    assert cos.mean().item() > 0.99
    assert not torch.equal(got, ref)


def test_calibration_file_round_trip_and_checks(tmp_path) -> None:  # type: ignore[no-untyped-def]
    net = _net(3)
    calib = calibrate_tower(net, _images(2), source="random")
    path = tmp_path / "c.json"
    calib.save(path)
    assert TowerCalibration.load(path) == calib
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(InputError, match="not a tower calibration"):
        TowerCalibration.load(tmp_path / "bad.json")
    with pytest.raises(InputError, match="calibrate this network"):
        build_int8_tower(_net(3, seed=4), calib)  # other weights
    with pytest.raises(InputError, match="no plain 3x3"):
        calibrate_tower(MCCNNAccurate(num_layers=2, num_features=8, fc_layers=1, fc_units=8), _images(1))


def test_environment_routes_the_cost_volume_through_int8(monkeypatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    net = _net(4)
    path = tmp_path / "c.json"
    calibrate_tower(net, _images(3)).save(path)
    left, right = _images(2, seed=3)
    monkeypatch.delenv(PRECISION_ENV, raising=False)
    assert int8_tower(net) is None
    ref = net.left_cost_volume(left, right, 8)
    monkeypatch.setenv(PRECISION_ENV, "int8")
    with pytest.raises(InputError, match="no calibration"):
        net.left_cost_volume(left, right, 8)
    monkeypatch.setenv(CALIBRATION_ENV, str(path))
    assert int8_tower(net) is int8_tower(net)  # cached
    got = net.left_cost_volume(left, right, 8, dtype=torch.bfloat16)  # the products stay float32 after int8
    assert got.shape == ref.shape and not torch.equal(got, ref)
    assert (got - ref).abs().max().item() < 0.1
    assert (got.argmin(1) == ref.argmin(1)).double().mean().item() > 0.9
    both = net.cost_volume(left, right, 8, border_fix=False)
    assert torch.allclose(both[0][:, :, :, 8:], got[:, :, :, 8:])
    monkeypatch.setenv(PRECISION_ENV, "int4")
    with pytest.raises(InputError, match=PRECISION_ENV):
        net.left_cost_volume(left, right, 8)
    monkeypatch.setenv(PRECISION_ENV, "int8")
    with pytest.raises(InputError, match="MC-CNN-fast-like"):
        MCCNNAccurate(num_layers=2, num_features=8, fc_layers=1, fc_units=8).cost_volume(left, right, 4)


@pytest.mark.parametrize("name", ["sl_fast_mb", "mccnn_fast_mb"])
def test_shipped_calibration_fits_the_pretrained_weights(name: str) -> None:
    from stereo_lightning.models.loading import load_matching_network

    if name.startswith("mccnn"):
        pytest.importorskip("mc_cnn", reason="the CNES weights come with the optional mccnn package")
    net = load_matching_network(name)
    digest = weights_digest(net)
    assert digest in SHIPPED_CALIBRATIONS
    assert len(SHIPPED_CALIBRATIONS[digest].scales) == len(net.convs)


def test_auto_takes_int8_only_for_calibrated_cpu_fast_towers(monkeypatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The default: int8 where a calibration of these weights exists, the float tower elsewhere (no error)."""
    monkeypatch.delenv(PRECISION_ENV, raising=False)
    monkeypatch.delenv(CALIBRATION_ENV, raising=False)
    net = _net(4)
    assert int8_tower(net) is None  # no calibration of these weights: float
    path = tmp_path / "c.json"
    calibrate_tower(net, _images(3)).save(path)
    monkeypatch.setenv(CALIBRATION_ENV, str(path))
    tower = int8_tower(net)
    assert tower is not None and int8_tower(net) is tower
    monkeypatch.setenv(PRECISION_ENV, "float")
    assert int8_tower(net) is None  # the float reference on request
    monkeypatch.setenv(PRECISION_ENV, "auto")
    accurate = MCCNNAccurate(num_layers=2, num_features=8, fc_layers=1, fc_units=8)
    assert int8_tower(accurate) is None  # not a plain fast tower: float, no error
    left, right = _images(2, seed=3)
    accurate.cost_volume(left, right, 4)


def test_auto_falls_back_to_float_with_a_warning_where_int8_cannot_be_built(monkeypatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    import stereo_lightning.models.quantized as quantized

    net = _net(3, seed=4)
    path = tmp_path / "c.json"
    calibrate_tower(net, _images(2)).save(path)
    monkeypatch.setenv(CALIBRATION_ENV, str(path))
    monkeypatch.setenv(PRECISION_ENV, "auto")
    monkeypatch.setattr(quantized, "_AUTO_FAILED", [])

    def broken(*_: object) -> None:
        raise ImportError("no torch.ao.quantization here")

    monkeypatch.setattr(quantized, "build_int8_tower", broken)
    with pytest.warns(UserWarning, match="float tower runs instead"):
        assert int8_tower(net) is None
    assert int8_tower(net) is None  # remembered: no second attempt, no second warning
    monkeypatch.setenv(PRECISION_ENV, "int8")
    with pytest.raises(ImportError):
        int8_tower(net)  # an explicit int8 does not fall back


@pytest.mark.parametrize("name", ["sl_fast_mb", "mccnn_fast_mb"])
def test_auto_runs_the_shipped_weights_in_int8(name: str, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from stereo_lightning.models.loading import load_matching_network

    if name.startswith("mccnn"):
        pytest.importorskip("mc_cnn", reason="the CNES weights come with the optional mccnn package")
    monkeypatch.delenv(PRECISION_ENV, raising=False)
    monkeypatch.delenv(CALIBRATION_ENV, raising=False)
    assert int8_tower(load_matching_network(name)) is not None


def test_auto_ignores_a_calibration_file_of_other_weights(monkeypatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv(PRECISION_ENV, "auto")
    other, net = _net(3, seed=5), _net(3, seed=6)
    path = tmp_path / "other.json"
    calibrate_tower(other, _images(2)).save(path)
    monkeypatch.setenv(CALIBRATION_ENV, str(path))
    assert int8_tower(other) is not None
    assert int8_tower(net) is None  # not its weights: the float tower, no error
    monkeypatch.setenv(PRECISION_ENV, "int8")
    with pytest.raises(InputError, match="calibration is of weights"):
        int8_tower(net)
