"""Export to ONNX / TorchScript: the written files run at other sizes than the traced one and agree with PyTorch."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

from stereo_lightning.cli import main
from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.models import MCCNNAccurate
from stereo_lightning.models.export import (
    METADATA_KEY,
    ExportedGraph,
    check_export,
    decision_path,
    export_network,
    run_exported,
)
from stereo_lightning.models.gdn import GlobalDisparityNetwork
from stereo_lightning.models.pretrained import MCCNN_PIP_HINT
from stereo_lightning.postprocess.gdn import GDNSelector

HAS_ORT = all(importlib.util.find_spec(name) is not None for name in ("onnx", "onnxruntime"))
HAS_MCCNN = importlib.util.find_spec("mc_cnn") is not None
TOLERANCE = 1e-4
#: Two sizes other than the traced one (24 x 40), one with a batch of 2.
SIZES = (((37, 53), 1), ((20, 71), 2))

FORMATS = [
    pytest.param("onnx", marks=pytest.mark.skipif(
        not HAS_ORT, reason='onnx / onnxruntime are not installed (pip install "stereo-lightning[export]")')),
    "torchscript",
]


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _check_sizes(graphs: list[ExportedGraph], fmt: str) -> None:
    for graph in graphs:
        assert graph.path.is_file() and graph.max_abs_diff is not None and graph.max_abs_diff <= TOLERANCE
        for size, batch in SIZES:
            diff = check_export(graph, fmt, size, batch)  # type: ignore[arg-type]
            print(f"{fmt} {graph.graph} {graph.path.name} {size} x{batch}: max |exported - PyTorch| = {diff:.3g}")
            assert diff <= TOLERANCE, (graph.graph, size, diff)


def _metadata(path: Path, fmt: str) -> dict[str, object]:
    if fmt == "onnx":
        import onnx

        props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
        return dict(json.loads(props[METADATA_KEY]))
    extra = {f"{METADATA_KEY}.json": ""}
    torch.jit.load(str(path), _extra_files=extra)
    return dict(json.loads(extra[f"{METADATA_KEY}.json"]))


@pytest.mark.skipif(not HAS_MCCNN, reason=f"the CNES 'mccnn' package is not installed (`{MCCNN_PIP_HINT}`)")
@pytest.mark.parametrize("fmt", FORMATS)
def test_mccnn_fast_mb_tower(tmp_path: Path, fmt: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("STEREO_LIGHTNING_TOWER_PRECISION", "float")  # the exported graph is the float tower
    out = tmp_path / f"fast.{fmt}"
    graphs = export_network("mccnn_fast_mb", fmt, out)  # type: ignore[arg-type]
    assert [g.graph for g in graphs] == ["tower"] and not decision_path(out).exists()
    _check_sizes(graphs, fmt)
    meta = _metadata(out, fmt)
    assert meta["graph"] == "tower" and meta["kind"] == "fast" and meta["num_features"] == 64
    # The documented layout: cost(d) = -<f_L(x), f_R(x - d)> is the network's own volume (before the border fix).
    network = graphs[0].module.network  # type: ignore[union-attr]
    left, right = torch.randn(2, 1, 1, 30, 41)
    features_l, features_r = (run_exported(out, [image], fmt)[0] for image in (left, right))  # type: ignore[arg-type]
    cost_l, _ = network.cost_volume(left, right, 8, border_fix=False)
    for d in (0, 3, 7):
        expected = -(features_l[..., d:] * features_r[..., : features_r.shape[-1] - d]).sum(1)
        assert torch.allclose(cost_l[:, d, :, d:], expected, atol=TOLERANCE)


@pytest.mark.parametrize("fmt", FORMATS)
def test_accurate_network_tower_and_decision(tmp_path: Path, fmt: str) -> None:
    torch.manual_seed(0)
    network = MCCNNAccurate(num_layers=3, num_features=16, fc_layers=2, fc_units=32)
    out = tmp_path / f"acrt.{fmt}"
    graphs = export_network(network, fmt, out)  # type: ignore[arg-type]
    assert [(g.graph, g.path) for g in graphs] == [("tower", out), ("decision", tmp_path / f"acrt.decision.{fmt}")]
    assert graphs[1].inputs == ("desc_left", "desc_right") and graphs[1].outputs == ("cost",)
    _check_sizes(graphs, fmt)
    assert _metadata(graphs[1].path, fmt)["graph"] == "decision"
    # tower + decision give the network's cost volume: cost(d, y, x) = decision(f_L(y, x), f_R(y, x - d))
    left, right = torch.randn(2, 1, 1, 17, 23)
    fl, fr = (run_exported(out, [image], fmt)[0] for image in (left, right))  # type: ignore[arg-type]
    cost_l, _ = network.cost_volume(left, right, 6, border_fix=False)
    d = 4
    pairs_l = fl[..., d:].permute(0, 2, 3, 1).reshape(-1, 16)
    pairs_r = fr[..., :-d].permute(0, 2, 3, 1).reshape(-1, 16)
    cost = run_exported(graphs[1].path, [pairs_l, pairs_r], fmt)[0]  # type: ignore[arg-type]
    assert torch.allclose(cost.view(17, 23 - d), cost_l[0, d, :, d:], atol=TOLERANCE)


def _gdn_checkpoint(path: Path, num_disp: int = 12) -> GlobalDisparityNetwork:
    """A checkpoint as ``stereo-lightning fit`` writes it for a GDNTask (weights trained or not: the same file)."""
    torch.manual_seed(1)
    network = GlobalDisparityNetwork(num_disp, precision="fp32", fc_bias=True)
    hparams = {"_class_path": "stereo_lightning.tasks.gdn.GDNTask",
               "network": {"class_path": "stereo_lightning.models.gdn.GlobalDisparityNetwork",
                           "init_args": {"num_disp": num_disp, "fc_bias": True, "precision": "auto"}}}
    torch.save({"state_dict": {f"network.{k}": v for k, v in network.state_dict().items()},
                "hyper_parameters": hparams, "pytorch-lightning_version": "2.6.6"}, path)
    return network


@pytest.mark.parametrize("fmt", FORMATS)
def test_gdn_checkpoint_from_the_command_line(tmp_path: Path, fmt: str, capsys: pytest.CaptureFixture[str]) -> None:
    checkpoint = tmp_path / "gdn.ckpt"
    _gdn_checkpoint(checkpoint)
    out = tmp_path / "gdn" / f"gdn.{fmt}"
    rows = main(["export", "--checkpoint", str(checkpoint), "--format", fmt, "--output", str(out)])
    assert [r["graph"] for r in rows] == ["gdn"] and rows[0]["max_abs_diff"] <= TOLERANCE
    assert "max |exported - PyTorch|" in capsys.readouterr().out
    graphs = export_network(str(checkpoint), fmt, out, force=True)  # type: ignore[arg-type]
    _check_sizes(graphs, fmt)
    assert _metadata(out, fmt)["num_disp"] == 12
    # The graph computes what the pipeline's GDN selection does, on a volume with fewer planes than num_disp.
    selector = GDNSelector.from_checkpoint(checkpoint, precision="fp32", restrict_to_volume=False)
    cost = torch.rand(1, 9, 26, 35) * 3
    padded = torch.cat([cost, torch.full((1, 3, 26, 35), float("inf"))], dim=1)
    log_prob, confidence, disparity = run_exported(out, [padded], fmt)  # type: ignore[arg-type]
    reference = selector.forward_all(cost)
    assert log_prob.shape == (1, 12, 26, 35)
    assert float((confidence - reference["confidence"]).abs().max()) <= TOLERANCE
    assert float((disparity != reference["disp"]).float().mean()) < 0.01  # argmax: near ties may differ


def test_bad_inputs_are_input_errors(tmp_path: Path) -> None:
    network = MCCNNAccurate(num_layers=2, num_features=8, fc_layers=1, fc_units=8)
    out = tmp_path / "net.pt"
    with pytest.raises(InputError, match="format must be"):
        export_network(network, "tflite", out)  # type: ignore[arg-type]
    with pytest.raises(MissingFileError, match=r"missing\.ckpt not found"):
        export_network(str(tmp_path / "missing.ckpt"), "torchscript", out)
    text = tmp_path / "notes.ckpt"
    text.write_text("not a checkpoint\n")
    with pytest.raises(InputError, match="not a PyTorch checkpoint"):
        export_network(str(text), "torchscript", out)
    with pytest.raises(InputError, match="is a folder"):
        export_network(network, "torchscript", tmp_path)
    # An existing decision file blocks the export too, and nothing is written.
    decision_path(out).write_bytes(b"keep")
    with pytest.raises(InputError, match=r"net\.decision\.pt exists; pass --force"):
        export_network(network, "torchscript", out)
    assert not out.exists() and decision_path(out).read_bytes() == b"keep"
    graphs = export_network(network, "torchscript", out, force=True)
    assert decision_path(out).read_bytes() != b"keep" and all(g.path.is_file() for g in graphs)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["net.decision.pt", "net.pt", "notes.ckpt"]
    with pytest.raises(InputError, match=r"--format"):
        main(["export", "--checkpoint", "mccnn_fast_mb", "--format", "tflite", "--output", str(out)])


def test_the_callers_network_is_left_as_it_was(tmp_path: Path) -> None:
    network = MCCNNAccurate(num_layers=2, num_features=8, fc_layers=1, fc_units=8).to(torch.bfloat16).train()
    export_network(network, "torchscript", tmp_path / "net.pt")
    assert network.training and next(network.parameters()).dtype == torch.bfloat16


@pytest.mark.parametrize("relu_after_fc3", [False, True])
def test_gdn_graph_is_the_dense_mode(relu_after_fc3: bool) -> None:
    from stereo_lightning.models.export import GDNGraph
    from stereo_lightning.models.gdn import cost_to_gdn_input

    torch.manual_seed(2)
    network = GlobalDisparityNetwork(10, precision="fp32", relu_after_fc3=relu_after_fc3).eval()
    cost = torch.randn(2, 10, 13, 21)
    cost[:, 7:] = float("inf")
    with torch.no_grad():
        log_prob, confidence, disparity = GDNGraph(network)(cost)
        dense = network.forward_dense(cost_to_gdn_input(cost), tile_rows=4)
    assert torch.allclose(log_prob, dense["log_prob"], atol=1e-5)
    assert torch.allclose(confidence, dense["confidence"], atol=1e-6)
    assert torch.equal(disparity, dense["log_prob"].argmax(1, keepdim=True).float())
