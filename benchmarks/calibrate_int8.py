"""Calibrate the int8 tower (``models/quantized.py``) of the fast networks on the training pairs of ../shared/realdata.

Both views of ``--pairs`` training pairs (evenly spaced over the manifest's scenes outside
``stereo_lightning.data.splits.REALDATA_VAL_IDS``, so the validation scenes that score the int8 path are never seen)
are fed, as the pipeline feeds them (``network_input``: the network's channels, normalised), to the float32 tower;
the histogram observer of PyTorch's ``x86`` engine fixes each layer's activation range. Prints the calibrations as
``SHIPPED_CALIBRATIONS`` entries and, with ``--out DIR``, writes ``<name>.int8.json`` files for
``STEREO_LIGHTNING_TOWER_CALIBRATION``.

Usage::

    python benchmarks/calibrate_int8.py [--networks mccnn_fast_mb sl_fast_mb] [--pairs 8] [--threads 1] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from stereo_lightning.data.splits import REALDATA_VAL_IDS
from stereo_lightning.io import read_image
from stereo_lightning.models.loading import load_matching_network
from stereo_lightning.models.quantized import calibrate_tower
from stereo_lightning.postprocess.runner import network_input

ROOT = Path(__file__).resolve().parents[1]

REALDATA = ROOT.parent / "shared" / "realdata" / "scenes.json"


def training_pairs(count: int) -> list[dict[str, str]]:
    """``count`` scenes of the manifest outside the validation ids, evenly spaced in manifest order."""
    scenes = [s for s in json.loads(REALDATA.read_text())["scenes"] if s["id"] not in REALDATA_VAL_IDS]
    if count >= len(scenes):
        return scenes
    step = len(scenes) / count
    return [scenes[int(i * step)] for i in range(count)]


def main() -> None:
    """Calibrate each network and print / write the results."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--networks", nargs="+", default=["mccnn_fast_mb", "sl_fast_mb"])
    parser.add_argument("--pairs", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if not REALDATA.is_file():
        raise SystemExit(f"calibrate_int8: {REALDATA} not found (the calibration needs ../shared/realdata)")
    torch.set_num_threads(args.threads)
    pairs = training_pairs(args.pairs)
    ids = [p["id"] for p in pairs]
    print(f"# calibration pairs ({len(ids)}): {', '.join(ids)}", file=sys.stderr)
    images = [torch.from_numpy(read_image(REALDATA.parent / p[side])).permute(2, 0, 1)[None].contiguous()
              for p in pairs for side in ("left", "right")]
    for name in args.networks:
        net = load_matching_network(name)
        start = time.perf_counter()
        source = (f"{name}: both views of {len(ids)} training pairs of ../shared/realdata ({', '.join(ids)}); "
                  "HistogramObserver, quint8, reduce_range")
        calib = calibrate_tower(net, (network_input(net, im) for im in images), source=source)
        print(f"# {name}: {time.perf_counter() - start:.1f} s", file=sys.stderr)
        print(f"    # {name}\n    {calib.digest!r}: TowerCalibration(\n        {calib.digest!r},\n"
              f"        {tuple(round(s, 9) for s in calib.scales)!r},\n        {calib.zero_points!r},\n"
              f"        {source!r}),")
        if args.out is not None:
            calib.save(args.out / f"{name}.int8.json")


if __name__ == "__main__":
    main()
