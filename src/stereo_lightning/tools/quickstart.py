"""``stereo-lightning quickstart``: the paper's whole chain on the embedded data, in about a quarter of an hour.

1. **Matching network**: ``fit --config configs/quickstart.yaml`` trains a slim λ-ResMatch on the embedded synthetic
   pairs (plus the real pairs of ``../shared/realdata`` other than Middlebury, when present).
2. **Cost patches → GDN**: ``fit --config configs/quickstart_gdn.yaml`` computes that network's volumes after SGM
   on the GDN's training pairs, stores them as 9×9×D cost patches and trains a Global Disparity Network with the
   reflective confidence loss on them. With ``../shared/realdata`` the GDN trains on the fixed split of
   ``configs/gdn_realdata.yaml`` (D = 128) and five Middlebury 2005/2006 pairs are held out; without it,
   ``configs/quickstart_gdn_synthetic.yaml`` trains on the synthetic training pairs.
3. **Pipeline, side by side**: on pairs neither network trained on (the held-out Middlebury pairs, or synthetic
   test pairs drawn with another seed) the Middlebury fast post-processing runs three times: with
   winner-takes-all, with the GDN's disparity (the confidence clause of the left-right check off) and with the GDN
   plus confidence refinement (the clause on, the paper's τ2 = 0.7 / τ3 = 0.1), next to OpenCV StereoSGBM. The
   table of bad-2 rates is printed and written with one picture per pair (left | ground truth | SGBM | WTA | GDN +
   CR, then the error maps) to ``output_dir``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

#: Synthetic test pairs: the same generator as the training pairs with another seed, so never trained on.
SYNTHETIC_TEST = {"num_pairs": 4, "height": 128, "width": 224, "max_disp": 40, "seed": 9001}
METHODS: tuple[str, ...] = ("sgbm", "wta", "gdn", "gdn_cr")
LABELS = {"sgbm": "OpenCV SGBM", "wta": "winner-takes-all", "gdn": "GDN", "gdn_cr": "GDN + conf. refinement"}


def _checkpoint(cli: Any) -> str:
    callback = cli.trainer.checkpoint_callback
    path = (callback.last_model_path or callback.best_model_path) if callback is not None else ""
    if not path:
        raise RuntimeError("the fit run wrote no checkpoint; enable a ModelCheckpoint callback in the config")
    return str(path)


def quickstart(
    config: str = "configs/quickstart.yaml",
    gdn_config: str = "configs/quickstart_gdn.yaml",
    gdn_synthetic_config: str = "configs/quickstart_gdn_synthetic.yaml",
    realdata: str = "../shared/realdata/scenes.json",
    output_dir: str = "outputs/quickstart",
    extra_args: list[str] | None = None,
    gdn_args: list[str] | None = None,
    threshold: float = 2.0,
) -> dict[str, Any]:
    """Run the main job end to end (see the module docstring).

    Args:
        config: the matching network's fit configuration.
        gdn_config: the GDN's fit configuration on real pairs (used when ``realdata`` exists).
        gdn_synthetic_config: the GDN's fit configuration on synthetic pairs (used otherwise).
        realdata: manifest of real pairs with ground truth.
        output_dir: folder of the pictures and ``results.json``.
        extra_args: more arguments of the matching network's ``fit``, e.g. ``["--trainer.max_epochs=1"]``.
        gdn_args: more arguments of the GDN's ``fit``.
        threshold: the bad-pixel threshold of the table (2 px, Middlebury's bad-2).

    Returns:
        ``{"pairs": per-pair rows, "mean": per-method means, "checkpoints": {...}}``.
    """
    from stereo_lightning.lightning_cli import main

    started = time.perf_counter()
    matching = _checkpoint(main(["fit", "--config", config, *(extra_args or [])]))
    print(f"matching network: {matching}")
    real = Path(realdata).is_file()
    args = ["fit", "--config", gdn_config if real else gdn_synthetic_config, "--data.matching", matching]
    if real:
        args.append(f"--data.root={realdata}")
    gdn_cli = main([*args, *(gdn_args or [])])
    gdn = _checkpoint(gdn_cli)
    print(f"global disparity network: {gdn}")
    if real:
        pairs = gdn_cli.datamodule.val_images
        where = f"the {len(pairs)} held-out real pairs of {realdata} (never trained on)"
    else:
        from stereo_lightning.data.datasets import SyntheticStereoDataset

        print(f"real pairs not found at {realdata}: scoring synthetic test pairs drawn with another seed")
        pairs = SyntheticStereoDataset(**SYNTHETIC_TEST)  # type: ignore[arg-type]  # ints of the named options
        where = f"{len(pairs)} synthetic test pairs (seed {SYNTHETIC_TEST['seed']}, never trained on)"
    rows = compare_pipelines(matching, gdn, pairs, output_dir, threshold)
    mean = {m: float(np.mean([r[m] for r in rows])) for m in METHODS}
    print()
    print(format_table(rows, mean, threshold, where))
    minutes = (time.perf_counter() - started) / 60
    print(f"\nwhole quickstart: {minutes:.1f} min; pictures and results.json in {output_dir}")
    result = {"pairs": rows, "mean": mean, "checkpoints": {"matching": matching, "gdn": gdn}, "minutes": minutes}
    from stereo_lightning.reporting import write_rows_json

    write_rows_json(Path(output_dir) / "results.json", result)
    return result


def compare_pipelines(matching: str, gdn: str, pairs: Any, output_dir: str,
                      threshold: float = 2.0) -> list[dict[str, Any]]:
    """Bad-N of SGBM and of the Middlebury fast pipeline with WTA, GDN and GDN + confidence refinement.

    Args:
        matching: the matching network's checkpoint (or a pretrained name such as ``mccnn_fast_mb``).
        gdn: the GDN's checkpoint.
        pairs: a dataset of pairs with ground truth.
        output_dir: folder of the per-pair pictures.
        threshold: bad-pixel threshold in pixels.

    Returns:
        One row per pair: ``id`` and the bad-N percentage of every method of :data:`METHODS`.
    """
    from stereo_lightning.io import write_image
    from stereo_lightning.metrics.functional import bad_pixel_rate
    from stereo_lightning.models.loading import PRETRAINED_NAMES, build_network, load_gdn
    from stereo_lightning.postprocess.gdn import GDNSelector
    from stereo_lightning.postprocess.pipeline import StereoPipeline
    from stereo_lightning.postprocess.runner import network_input
    from stereo_lightning.signals import check_stop
    from stereo_lightning.tools.sgbm import sgbm_disparity

    pretrained = matching if matching in PRETRAINED_NAMES else None
    network = build_network(None, None if pretrained else matching, pretrained, None,  # type: ignore[arg-type]
                            owner="quickstart").eval()
    selector = GDNSelector.from_network(load_gdn(gdn))
    pipelines = {
        "wta": StereoPipeline.preset("middlebury_fast"),
        # tau_confidence above any sigmoid output: the confidence clause never fires (plain left-right check)
        "gdn": StereoPipeline.preset("middlebury_fast", selector=selector, tau_confidence=2.0),
        "gdn_cr": StereoPipeline.preset("middlebury_fast", selector=selector),
    }
    rows: list[dict[str, Any]] = []
    for index in range(len(pairs)):
        check_stop(f"after comparing {index} of {len(pairs)} pairs; the trained checkpoints "
                   f"({matching}, {gdn}) and the {index} pictures in {output_dir} are complete; rerun the same "
                   "command to train and compare again")
        sample = pairs[index]
        target, valid = sample["disp"][None], sample["valid"][None]
        max_disp = int(sample["max_disp"])
        start = time.perf_counter()
        disps = {"sgbm": torch.from_numpy(sgbm_disparity(sample["left"], sample["right"], max_disp))[None, None]}
        with torch.inference_mode():  # the network's volumes once; each pipeline post-processes its own copy
            left, right = (network_input(network, sample[view][None]) for view in ("left", "right"))
            cost_left, cost_right = network.cost_volume(left, right, max_disp)
            for name, pipeline in pipelines.items():
                disps[name] = pipeline(cost_left.clone(), cost_right.clone(), left, right, max_disp)["disp"].cpu()
        del cost_left, cost_right
        row: dict[str, Any] = {"id": sample["id"], "seconds": time.perf_counter() - start}
        for name, disp in disps.items():
            row[name] = 100.0 * float(bad_pixel_rate(disp, target, valid, threshold))
        rows.append(row)
        print(f"[{index + 1}/{len(pairs)}] {sample['id']}: " + ", ".join(
            f"{LABELS[m]} {row[m]:.2f} %" for m in METHODS) + f" ({row['seconds']:.1f} s)")
        write_image(Path(output_dir) / f"{sample['id']}.png", _picture(sample, disps, threshold))
    return rows


def _picture(sample: dict[str, Any], disps: dict[str, torch.Tensor], threshold: float) -> np.ndarray:
    """Left | GT | SGBM | WTA | GDN + CR, then under each method its error map (green correct, red wrong)."""
    from stereo_lightning.viz import colorize_disparity, error_map, make_stereo_grid

    max_disp = float(sample["max_disp"])
    target = sample["disp"][0].numpy()
    valid = sample["valid"].numpy()
    maps = {name: disps[name][0, 0].numpy() for name in ("sgbm", "wta", "gdn_cr")}
    left = sample["left"].numpy()
    left = np.repeat(left, 3, axis=0) if left.shape[0] == 1 else left[:3]
    left_u8 = (np.clip(left.transpose(1, 2, 0), 0.0, 1.0) * 255).astype(np.uint8)
    top = [left_u8, colorize_disparity(target, max_disp=max_disp, valid=valid),
           *(colorize_disparity(d, max_disp=max_disp) for d in maps.values())]
    blank = np.full_like(left_u8, 255)  # the error maps stand under the disparity maps they belong to
    bottom = [blank, blank, *(error_map(d, target, valid, threshold=threshold) for d in maps.values())]
    return make_stereo_grid([top, bottom])


def format_table(rows: list[dict[str, Any]], mean: dict[str, float], threshold: float, where: str) -> str:
    """Markdown table: one row per pair, one column per method, the mean last."""
    head = f"**bad-{threshold:g} (% of ground-truth pixels off by more than {threshold:g} px)** on {where}"
    lines = [head, "", "| pair | " + " | ".join(LABELS[m] for m in METHODS) + " |",
             "|---|" + "---:|" * len(METHODS)]
    lines += ["| " + r["id"] + " | " + " | ".join(f"{r[m]:.2f}" for m in METHODS) + " |" for r in rows]
    lines.append("| **mean** | " + " | ".join(f"**{mean[m]:.2f}**" for m in METHODS) + " |")
    return "\n".join(lines)


__all__ = ["compare_pipelines", "format_table", "quickstart"]
