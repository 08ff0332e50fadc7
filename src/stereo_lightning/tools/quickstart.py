"""``stereo-lightning quickstart``: train on the embedded data, then evaluate on the real pairs that are present."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def quickstart(
    config: str = "configs/quickstart.yaml",
    realdata: str = "../shared/realdata/scenes.json",
    eval_include: str | None = "Middlebury",
    output_dir: str = "outputs/quickstart",
    extra_args: list[str] | None = None,
) -> dict[str, Any]:
    """Run the main job end to end.

    1. ``stereo-lightning fit --config <config>`` (synthetic pairs, plus the non-Middlebury real pairs when the
       manifest exists), writing TensorBoard logs and checkpoints under ``logs/``.
    2. Winner-takes-all bad-2 of the trained network and of the same network untrained on the real pairs selected
       by ``eval_include`` (held out from training), with disparity and error pictures in ``output_dir``.
    3. The whole post-processing chain (Middlebury fast preset with the left-right check and interpolation) with
       the trained network on the same pairs, and its bad-2 table.
       Steps 2 and 3 are skipped, with a message, where the manifest is absent.

    Args:
        config: the fit configuration.
        realdata: manifest of real pairs with ground truth.
        eval_include: regex on scene id / family of the pairs to evaluate on.
        output_dir: folder for pictures and the JSON results.
        extra_args: more ``fit`` arguments, e.g. ``["--trainer.max_epochs=1"]``.

    Returns:
        The evaluation results (empty when no real pairs were found).
    """
    from stereo_lightning.cli import main
    from stereo_lightning.tools.evaluate import evaluate

    cli = main(["fit", "--config", config, *(extra_args or [])])
    callback = cli.trainer.checkpoint_callback
    checkpoint = (callback.best_model_path or callback.last_model_path) if callback is not None else ""
    if not checkpoint:
        raise RuntimeError("the fit run wrote no checkpoint; enable a ModelCheckpoint callback in the config")
    print(f"checkpoint: {checkpoint}")
    if not Path(realdata).is_file():
        print(f"real pairs not found at {realdata}: skipping the real-data evaluation")
        return {}
    results = evaluate(
        checkpoint=checkpoint,
        dataset="manifest",
        root=realdata,
        include=eval_include,
        threshold=2.0,
        mask="all",
        compare_untrained=True,
        output_dir=output_dir,
        json_out=str(Path(output_dir) / "wta_results.json"),
    )
    results["pipeline"] = pipeline_errors(checkpoint, realdata, eval_include, output_dir)
    return results


def pipeline_errors(
    checkpoint: str, manifest: str, include: str | None, output_dir: str, preset: str = "middlebury_fast"
) -> list[dict[str, Any]]:
    """Run the whole post-processing chain with the trained network and print its bad-2 table.

    Args:
        checkpoint: the trained ``MatchingCostTask`` checkpoint.
        manifest: manifest of the pairs.
        include: regex on scene id / family of the pairs.
        output_dir: folder for the colourised disparities (``<id>_pipeline.png``).
        preset: :meth:`StereoPipeline.preset` name (the "ours" variant: left-right check and interpolation on).

    Returns:
        One row per pair: ``id``, ``bad`` (percent), ``seconds``.
    """
    import time

    from stereo_lightning.data.registry import make_dataset
    from stereo_lightning.io import write_image
    from stereo_lightning.metrics.functional import bad_pixel_rate
    from stereo_lightning.postprocess import StereoPipeline
    from stereo_lightning.tools.evaluate import load_network
    from stereo_lightning.viz import colorize_disparity

    network = load_network(checkpoint).eval()
    pipeline = StereoPipeline.preset(preset, variant="ours")
    dataset = make_dataset("manifest", manifest, include=include)
    rows = []
    for i in range(len(dataset)):
        sample = dataset[i]
        start = time.perf_counter()
        out = pipeline.run_network(network, sample["left"][None], sample["right"][None], int(sample["max_disp"]))
        seconds = time.perf_counter() - start
        disp = out["disp"].cpu()
        bad = 100.0 * float(bad_pixel_rate(disp, sample["disp"][None], sample["valid"][None], 2.0))
        rows.append({"id": sample["id"], "bad": bad, "seconds": seconds})
        print(f"[{i + 1}/{len(dataset)}] {sample['id']}: pipeline bad-2 {bad:.2f} %  ({seconds:.1f} s)")
        picture = colorize_disparity(disp[0, 0].numpy(), max_disp=float(sample["max_disp"]))
        write_image(Path(output_dir) / f"{sample['id']}_pipeline.png", picture)
    mean = sum(r["bad"] for r in rows) / max(len(rows), 1)
    print(f"| pair | {preset} pipeline bad-2 % |\n|---|---:|")
    for r in rows:
        print(f"| {r['id']} | {r['bad']:.2f} |")
    print(f"| **mean** | **{mean:.2f}** |")
    return rows
