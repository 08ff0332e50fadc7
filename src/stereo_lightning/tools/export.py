"""``stereo-lightning export``: a matching network or a trained GDN as an ONNX or TorchScript file.

``--checkpoint`` is a pretrained name (``mccnn_fast_mb``, ``mccnn_acrt_mb``), a ``MatchingCostTask`` checkpoint or
a ``GDNTask`` checkpoint; which graphs are written, their inputs and outputs are described in
:mod:`stereo_lightning.models.export` and ``docs/export.md``. Each file is checked on an input of another size than
the traced one and the largest absolute difference to PyTorch is printed.
"""

from __future__ import annotations

from typing import Any

from stereo_lightning.models.export import ExportFormat, export_network


def export(checkpoint: str, output: str, format: ExportFormat = "onnx", force: bool = False,
           check: bool = True) -> list[dict[str, Any]]:
    """Export the network of ``checkpoint`` to ``output`` (and ``<stem>.decision<suffix>`` for its decision network).

    Args:
        checkpoint: a pretrained name (mccnn_fast_mb, mccnn_acrt_mb), a MatchingCostTask or a GDNTask checkpoint.
        output: the file to write (the tower of a matching network, or the GDN).
        format: onnx or torchscript.
        force: replace existing files.
        check: run each written file on another image size and print the largest absolute difference to PyTorch
            (ONNX: where onnxruntime is installed).

    Returns:
        One dict per written file: ``path``, ``graph``, ``inputs``, ``outputs``, ``max_abs_diff``.
    """
    rows = []
    for graph in export_network(checkpoint, format, output, force=force, check=check):
        if graph.max_abs_diff is not None:
            diff = f"{graph.max_abs_diff:.3g}"
        else:
            diff = "not checked" + ("" if not check else " (onnxruntime is not installed)")
        print(f"{graph.path}: {graph.graph} graph, inputs {', '.join(graph.inputs)} -> outputs "
              f"{', '.join(graph.outputs)}; max |exported - PyTorch| = {diff}")
        rows.append({"path": str(graph.path), "graph": graph.graph, "inputs": list(graph.inputs),
                     "outputs": list(graph.outputs), "max_abs_diff": graph.max_abs_diff})
    return rows
