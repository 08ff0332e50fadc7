"""``stereo-lightning quickstart``: the paper's whole chain on the embedded data, in about 22 CPU-minutes.

1. **Matching network**: ``fit --config configs/quickstart.yaml`` trains a slim λ-ResMatch on the embedded synthetic
   pairs (plus the real pairs of ``../shared/realdata`` other than Middlebury, when present).
2. **Cost patches → GDN**: ``fit --config configs/gdn/base.yaml --config configs/quickstart/gdn.yaml`` computes
   that network's volumes after SGM on the GDN's training pairs, stores them as 9×9×D cost patches and trains a
   Global Disparity Network with the reflective confidence loss on them. With ``../shared/realdata`` the GDN
   trains on real pairs outside the families of :data:`HELD_OUT` (D = 128, plus their mirrored right views) and
   validates on one more scene (its checkpoint selection and refinement calibration); the five Middlebury
   2005/2006 pairs of :data:`HELD_OUT` are neither trained nor validated on. Without it,
   ``configs/quickstart/gdn_synthetic.yaml`` trains and validates on the synthetic pairs of step 1. The budgets
   are step counts, so a run gives the same networks on any machine. The GDN kept is ``selected.ckpt``
   (:class:`~stereo_lightning.callbacks.StartCheckpoint`): the best checkpoint on validation when it beats
   winner-takes-all there, else the GDN's residual start, which *is* winner-takes-all (refinement off).
3. **Pipeline, side by side**: on pairs neither network trained on (the held-out Middlebury pairs, or synthetic
   test pairs drawn with another seed) the Middlebury fast post-processing runs three times: with
   winner-takes-all, with the GDN's disparity (the confidence clause of the left-right check off) and with the GDN
   plus confidence refinement (the clause with the τ2 / τ3 calibrated in the GDN checkpoint, else the paper's
   0.7 / 0.1), all on the same volumes, next to OpenCV StereoSGBM. The table of bad-2 rates on ALL and NOC pixels
   side by side (NOC: the synthetic generator's exact occlusion mask, or for the Middlebury pairs the ground-truth
   cross-check of :mod:`stereo_lightning.data.occlusion`) is printed and written with one picture per pair (left |
   ground truth | SGBM | WTA | GDN + CR, titled with their bad-2 on ALL, then the error maps, a colour bar of the
   disparity range and a legend of the error colours) to ``output_dir`` (:mod:`stereo_lightning.tasks.comparison`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from stereo_lightning.errors import InputError
from stereo_lightning.tasks.comparison import compare_pipelines, format_table, mean_scores

#: The real pairs scored (with ``../shared/realdata``): the Middlebury 2005/2006 pairs held out of the GDN's
#: training and validation (configs/quickstart/gdn.yaml) and of the matching network's (configs/quickstart.yaml).
HELD_OUT = ("mb2005h_laundry", "mb2005h_moebius", "mb2005h_reindeer", "mb2006h_cloth3", "mb2006h_wood2")
#: Synthetic test pairs: the same generator as the training pairs with another seed, so never trained on.
SYNTHETIC_TEST = {"num_pairs": 4, "height": 128, "width": 224, "max_disp": 40, "seed": 9001}


def _checkpoint(cli: Any) -> str:
    """The checkpoint the fit keeps: ``selected.ckpt``, else ``last.ckpt``, else the best.

    ``selected.ckpt`` is :class:`~stereo_lightning.callbacks.StartCheckpoint`'s (when the run has one);
    ``last.ckpt`` holds the final weights (:class:`~stereo_lightning.callbacks.LastCheckpoint`).
    """
    from stereo_lightning.callbacks import StartCheckpoint

    for cb in cli.trainer.callbacks:
        if isinstance(cb, StartCheckpoint) and cb.selected is not None:
            print(f"kept: the {cb.selected['kind']} checkpoint (the trained GDN's best validation bad "
                  f"{cb.selected['score']:.2f} % vs winner-takes-all {cb.selected['baseline']:.2f} %)")
            return str(cb.selected["path"])
    callbacks = cli.trainer.checkpoint_callbacks
    last = [cb.last_model_path for cb in callbacks if getattr(cb, "last_model_path", "")]
    best = [cb.best_model_path for cb in callbacks if getattr(cb, "best_model_path", "")]
    path = (last or best or [""])[0]
    if not path:
        raise RuntimeError("the fit run wrote no checkpoint; enable a ModelCheckpoint callback in the config")
    return str(path)


def quickstart(
    config: str = "configs/quickstart.yaml",
    gdn_base: str | None = "configs/gdn/base.yaml",
    gdn_config: str = "configs/quickstart/gdn.yaml",
    gdn_synthetic_config: str = "configs/quickstart/gdn_synthetic.yaml",
    realdata: str = "../shared/realdata/scenes.json",
    output_dir: str = "outputs/quickstart",
    extra_args: list[str] | None = None,
    gdn_args: list[str] | None = None,
    threshold: float = 2.0,
    held_out: tuple[str, ...] = HELD_OUT,
) -> dict[str, Any]:
    """Run the main job end to end (see the module docstring).

    Args:
        config: the matching network's fit configuration.
        gdn_base: the GDN trainings' shared configuration, stacked under ``gdn_config`` or ``gdn_synthetic_config``
            (configs/README.md); ``None`` runs those alone.
        gdn_config: the GDN's fit configuration on real pairs (used when ``realdata`` exists).
        gdn_synthetic_config: the GDN's fit configuration on synthetic pairs (used otherwise).
        realdata: manifest of real pairs with ground truth.
        output_dir: folder of the pictures and ``results.json``.
        extra_args: more arguments of the matching network's ``fit``, e.g. ``["--trainer.max_epochs=1"]``.
        gdn_args: more arguments of the GDN's ``fit``.
        threshold: the bad-pixel threshold of the table (2 px, Middlebury's bad-2).
        held_out: the real pairs scored (ids of ``realdata``; none of them may train or validate the GDN).

    Returns:
        ``{"pairs": per-pair rows, "mean": per-method means (ALL: ``"wta"``..., NOC: ``"wta_noc"``...),
        "checkpoints": {...}}``.
    """
    from stereo_lightning.lightning_cli import main

    started = time.perf_counter()
    phases: dict[str, float] = {}
    matching = _checkpoint(main(["fit", "--config", config, *(extra_args or [])]))
    phases["matching network"] = time.perf_counter() - started
    print(f"matching network: {matching}")
    real = Path(realdata).is_file()
    bases = ["--config", gdn_base] if gdn_base else []
    args = ["fit", *bases, "--config", gdn_config if real else gdn_synthetic_config, "--data.matching", matching]
    if real:
        args.append(f"--data.root={realdata}")
    gdn_cli = main([*args, *(gdn_args or [])])
    gdn = _checkpoint(gdn_cli)
    phases["cost patches and GDN"] = time.perf_counter() - started - sum(phases.values())
    print(f"global disparity network: {gdn}")
    if real:
        datamodule = gdn_cli.datamodule
        seen = {str(i).removesuffix("~mirrored") for part in (datamodule.train_images, datamodule.val_images)
                if part is not None for i in getattr(part, "ids", [])}
        if seen & set(held_out):
            raise InputError(f"quickstart: the held-out pairs {sorted(seen & set(held_out))} are in the GDN's "
                             f"training or validation split ({gdn_config}); score other pairs (held_out)")
        pairs = datamodule.make_dataset("all", list(held_out))
        where = f"the {len(pairs)} held-out real pairs of {realdata} (never trained or validated on)"
    else:
        from stereo_lightning.data.datasets import SyntheticStereoDataset

        print(f"real pairs not found at {realdata}: scoring synthetic test pairs drawn with another seed")
        pairs = SyntheticStereoDataset(**SYNTHETIC_TEST)  # type: ignore[arg-type]  # ints of the named options
        where = f"{len(pairs)} synthetic test pairs (seed {SYNTHETIC_TEST['seed']}, never trained on)"
    rows = compare_pipelines(matching, gdn, pairs, output_dir, threshold)
    phases["comparison"] = time.perf_counter() - started - sum(phases.values())
    mean = mean_scores(rows)
    print()
    print(format_table(rows, mean, threshold, where))
    minutes = (time.perf_counter() - started) / 60
    print(f"\nwhole quickstart: {minutes:.1f} min (" + ", ".join(f"{k} {v / 60:.1f}" for k, v in phases.items())
          + f" min); pictures and results.json in {output_dir}")
    result = {"pairs": rows, "mean": mean, "checkpoints": {"matching": matching, "gdn": gdn}, "minutes": minutes,
              "phase_minutes": {k: v / 60 for k, v in phases.items()}}
    from stereo_lightning.reporting import write_rows_json

    write_rows_json(Path(output_dir) / "results.json", result)
    return result


__all__ = ["HELD_OUT", "quickstart"]
