"""The architecture ablation of Shaked & Wolf (2017) at CPU scale: trains every row, scores it, writes docs/ablation.md.

Every matching network trains from ``configs/ablation/base.yaml`` plus its row file (same patch pairs, same number of
steps: equal training examples per architecture) for each seed, then runs through the whole Middlebury
post-processing on the five held-out pairs (``configs/ablation/test_fast.yaml`` for the dot-product networks,
``test_acrt.yaml`` for the decision-network ones). The Global Disparity Network rows train a GDN on the cost
patches of the λ-ResMatch fast network of the same seed and score the fast pipeline with the GDN replacing
winner-takes-all, without and with the confidence refinement.

Each (row, seed) is a few ``stereo-lightning`` commands run as subprocesses; a finished one leaves
``<workdir>/results/<row>_seed<seed>.json`` and is skipped on the next run, so an interrupted run goes on where it
stopped. ``--jobs 2`` runs two at once with one thread each (faster for these small networks on 2 cores)::

    python experiments/ablation.py run --seeds 1 2 3 --jobs 2
    python experiments/ablation.py report            # docs/ablation.md from the results found
    python experiments/ablation.py run --rows mccnn_fast --seeds 1 --steps 200   # a quick look at one row
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import textwrap
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CONFIGS = Path("configs/ablation")
HELD_OUT = ("mb2005h_laundry", "mb2005h_moebius", "mb2005h_reindeer", "mb2006h_cloth3", "mb2006h_wood2")


@dataclass(frozen=True)
class Row:
    """One row of the report: a matching network (``config``) or a GDN variant on top of one (``gdn``)."""

    name: str
    label: str
    table: str
    config: str = ""
    test: str = "test_fast"
    gdn: str = ""  # "wta" | "gdn" | "gdn_cr": the pipeline's selection on the λ-ResMatch fast volumes
    paper: str = ""  # what the paper reports for the row, as text


ROWS: tuple[Row, ...] = (
    Row("mccnn_fast", "MC-CNN fast", "fast", "mccnn_fast", paper="MB fast 9.87 (component table)"),
    Row("resmatch_fast", "λ-ResMatch fast", "fast", "resmatch_fast", paper="MB fast 9.08 (component table)"),
    Row("mccnn_acrt", "MC-CNN accurate", "accurate", "mccnn_acrt", "test_acrt", paper="MB 9.73 (Table 3)"),
    Row("resmatch_acrt", "λ-ResMatch accurate (λ/λ, BCE only)", "accurate", "resmatch_acrt", "test_acrt",
        paper="MB 9.60 (Table 3)"),
    Row("resmatch_hybrid", "λ-ResMatch hybrid (0.8 BCE + 0.2 hinge)", "accurate", "resmatch_hybrid", "test_acrt",
        paper="MB 9.53 (Table 3)"),
    Row("mccnn_acrt_he", "MC-CNN accurate, He initialisation", "accurate", "mccnn_acrt_he", "test_acrt",
        paper="(not in the paper)"),
    Row("resmatch_acrt_he", "λ-ResMatch accurate (λ/λ, BCE), He initialisation", "accurate", "resmatch_acrt_he",
        "test_acrt", paper="(not in the paper)"),
    Row("gdn_wta", "winner-takes-all", "gdn", gdn="wta", paper="KITTI 2015 fast 3.69 (component table)"),
    Row("gdn", "GDN (confidence clause off)", "gdn", gdn="gdn", paper="KITTI 2015 fast 3.18 (component table)"),
    Row("gdn_cr", "GDN + confidence refinement", "gdn", gdn="gdn_cr", paper="KITTI 2015 fast 3.16 (component table)"),
    Row("resmatch_acrt_inner_a_outer_a", "inner / outer A / A", "table3", "resmatch_acrt_inner_a_outer_a",
        "test_acrt", paper="MB 9.63 (Table 3)"),
    Row("resmatch_acrt_inner_lambda_outer_a", "inner / outer λ / A", "table3", "resmatch_acrt_inner_lambda_outer_a",
        "test_acrt", paper="MB 9.83 (Table 3)"),
    Row("resmatch_acrt_inner_a_outer_lambda", "inner / outer A / λ", "table3", "resmatch_acrt_inner_a_outer_lambda",
        "test_acrt", paper="MB 10.3 (Table 3)"),
)
BY_NAME = {row.name: row for row in ROWS}


@dataclass
class Job:
    """The commands of one (row, seed), run in order; ``after`` names the jobs it needs."""

    key: str
    commands: list[list[str]]
    outputs: list[Path]
    after: list[str] = field(default_factory=list)

    def done(self) -> bool:
        """Whether every output of the job is on disk."""
        return all(path.is_file() for path in self.outputs)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "stereo_lightning", *args]


def _checkpoint(workdir: Path, name: str, seed: int) -> Path:
    return workdir / "logs" / name / f"seed{seed}" / "checkpoints" / "last.ckpt"


def _fit(workdir: Path, configs: list[str], name: str, seed: int, steps: int | None, extra: list[str]) -> list[str]:
    args = ["fit"]
    for config in configs:
        args += ["--config", str(CONFIGS / f"{config}.yaml")]
    args += ["--seed_everything", str(seed), f"--trainer.logger.init_args.save_dir={workdir / 'logs'}",
             f"--trainer.logger.init_args.name={name}", f"--trainer.logger.init_args.version=seed{seed}",
             "--trainer.enable_progress_bar=false", *extra]
    if steps is not None:
        args.append(f"--trainer.max_steps={steps}")
    return _cli(*args)


def _test(workdir: Path, config: str, checkpoint: Path, result: Path, extra: list[str]) -> list[str]:
    return _cli("test", "--config", str(CONFIGS / f"{config}.yaml"), f"--model.checkpoint={checkpoint}",
                f"--model.results_file={result}", f"--trainer.logger.init_args.save_dir={workdir / 'logs'}",
                "--trainer.enable_progress_bar=false", *extra)


def result_path(workdir: Path, name: str, seed: int) -> Path:
    """Where the per-pair rows of one (row, seed) are written."""
    return workdir / "results" / f"{name}_seed{seed}.json"


def plan(workdir: Path, rows: list[str], seeds: list[int], steps: int | None, gdn_steps: int | None) -> list[Job]:
    """The jobs of ``rows`` x ``seeds`` in the order of :data:`ROWS` (the GDN rows after λ-ResMatch fast)."""
    jobs: list[Job] = []
    wanted = [row for row in ROWS if row.name in rows]
    gdn_rows = [row for row in wanted if row.gdn]
    for row in wanted:
        if row.gdn:
            continue
        for seed in seeds:
            ckpt = _checkpoint(workdir, row.name, seed)
            out = result_path(workdir, row.name, seed)
            jobs.append(Job(f"{row.name}_seed{seed}", [
                _fit(workdir, ["base", row.config], row.name, seed, steps, []),
                _test(workdir, row.test, ckpt, out, [])], [out]))
        if row.name == "resmatch_fast" and gdn_rows:
            for seed in seeds:
                jobs.append(_gdn_job(workdir, seed, gdn_rows, gdn_steps))
    if gdn_rows and "resmatch_fast" not in rows:
        jobs += [_gdn_job(workdir, seed, gdn_rows, gdn_steps) for seed in seeds]
    return jobs


def _gdn_job(workdir: Path, seed: int, rows: list[Row], steps: int | None) -> Job:
    matching = _checkpoint(workdir, "resmatch_fast", seed)
    gdn = _checkpoint(workdir, "gdn", seed)
    commands = [_fit(workdir, ["gdn"], "gdn", seed, steps, [f"--data.matching={matching}",
                     f"--data.cache_dir={workdir / 'cost_patches'}"])]
    outputs = []
    for row in rows:
        out = result_path(workdir, row.name, seed)
        extra = [] if row.gdn == "wta" else [f"--model.gdn_checkpoint={gdn}"]
        if row.gdn == "gdn":  # τ2 above any sigmoid output: the confidence clause never fires
            extra.append("--model.pipeline.init_args.tau_confidence=2.0")
        commands.append(_test(workdir, "test_fast", matching, out, extra))
        outputs.append(out)
    return Job(f"gdn_seed{seed}", commands, outputs, after=[f"resmatch_fast_seed{seed}"])


def _run_job(job: Job, workdir: Path, threads: int) -> float:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "PYTHONUNBUFFERED": "1"}
    log = workdir / "logs" / f"{job.key}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with log.open("a") as stream:
        for command in job.commands:
            stream.write("$ " + " ".join(command) + "\n")
            stream.flush()
            code = subprocess.call(command, stdout=stream, stderr=subprocess.STDOUT, env=env)
            if code != 0:
                raise RuntimeError(f"{job.key}: `{' '.join(command[2:5])} ...` exited with {code}; see {log}")
    seconds = time.perf_counter() - start
    meta = workdir / "results" / f"{job.key}.meta.json"
    meta.write_text(json.dumps({"seconds": seconds, "threads": threads,
                                "commands": [" ".join(c[2:]) for c in job.commands]}, indent=1))
    return seconds


def run(workdir: Path, jobs: list[Job], parallel: int, threads: int | None = None) -> None:
    """Run the jobs not done yet, ``parallel`` at a time (``threads`` each: the cores split), after their needs."""
    (workdir / "results").mkdir(parents=True, exist_ok=True)
    threads = threads or max(1, (os.cpu_count() or 1) // parallel)
    pending = [job for job in jobs if not job.done()]
    finished = {job.key for job in jobs if job.done()}
    print(f"{len(pending)} of {len(jobs)} jobs to run ({len(finished)} done), {parallel} at a time, "
          f"{threads} thread(s) each; logs in {workdir / 'logs'}", flush=True)
    keys = {job.key for job in jobs}
    # a need outside this run (``--rows gdn`` alone) counts as met: its checkpoint must exist already
    finished |= {dep for job in jobs for dep in job.after if dep not in keys}
    failed: set[str] = set()
    running: dict[Future[float], Job] = {}
    with ThreadPoolExecutor(max_workers=parallel) as pool:
        while pending or running:
            for job in list(pending):
                if len(running) >= parallel:
                    break
                if any(dep in failed for dep in job.after):
                    pending.remove(job)
                    failed.add(job.key)
                    print(f"skip {job.key}: a job it needs failed", flush=True)
                elif all(dep in finished for dep in job.after):
                    pending.remove(job)
                    running[pool.submit(_run_job, job, workdir, threads)] = job
                    print(f"start {job.key}", flush=True)
            if not running:
                break
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for future in done:
                job = running.pop(future)
                try:
                    print(f"done  {job.key} in {future.result():.0f} s", flush=True)
                    finished.add(job.key)
                except RuntimeError as err:
                    print(f"FAILED {err}", flush=True)
                    failed.add(job.key)
    if failed:
        raise SystemExit(f"{len(failed)} job(s) failed: {', '.join(sorted(failed))}")


# ------------------------------------------------------------------------------------------------ report
def _mean(values: list[float]) -> float:
    return sum(values) / len(values)


def _std(values: list[float]) -> float:
    if len(values) < 2:
        return float("nan")
    mean = _mean(values)
    return math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))


def collect(workdir: Path) -> dict[str, dict[int, list[dict[str, Any]]]]:
    """``{row: {seed: per-pair rows}}`` of every finished (row, seed) under ``workdir/results``."""
    found: dict[str, dict[int, list[dict[str, Any]]]] = {}
    for row in ROWS:
        for path in sorted((workdir / "results").glob(f"{row.name}_seed*.json")):
            if path.name.endswith(".meta.json"):
                continue
            seed = int(path.stem.rsplit("_seed", 1)[1])
            pairs = json.loads(path.read_text())
            ids = {p["id"] for p in pairs}
            if ids != set(HELD_OUT):
                raise ValueError(f"{path}: scores pairs {sorted(ids)}, expected the held-out {list(HELD_OUT)}")
            found.setdefault(row.name, {})[seed] = pairs
    return found


def summarize(pairs_by_seed: dict[int, list[dict[str, Any]]], metric: str = "bad2_all") -> dict[str, Any]:
    """Mean over the held-out pairs per seed, then the mean, sample std, min and max over seeds."""
    per_seed = {seed: _mean([float(p[metric]) for p in pairs]) for seed, pairs in sorted(pairs_by_seed.items())}
    values = list(per_seed.values())
    return {"per_seed": per_seed, "mean": _mean(values), "std": _std(values), "min": min(values),
            "max": max(values), "n": len(values)}


def _cell(summary: dict[str, Any] | None) -> str:
    if summary is None:
        return "not run"
    spread = "" if summary["n"] < 2 else f" ± {summary['std']:.2f}"
    return f"{summary['mean']:.2f}{spread}"


def _seeds(summary: dict[str, Any] | None) -> str:
    if summary is None:
        return ""
    return " / ".join(f"{v:.2f}" for v in summary["per_seed"].values())


def verdicts(stats: dict[str, dict[str, Any]]) -> list[str]:
    """One sentence per claim: "holds" (better in every seed), "does not hold" (in none), else "not resolved"."""
    claims = [
        ("λ-ResMatch fast beats MC-CNN fast", "resmatch_fast", "mccnn_fast"),
        ("λ-ResMatch accurate (λ/λ) beats MC-CNN accurate", "resmatch_acrt", "mccnn_acrt"),
        ("λ-ResMatch accurate (λ/λ) beats MC-CNN accurate with the He initialisation", "resmatch_acrt",
         "mccnn_acrt_he"),
        ("the He initialisation helps MC-CNN accurate (not a claim of the paper)", "mccnn_acrt_he", "mccnn_acrt"),
        ("the hybrid loss improves λ-ResMatch accurate", "resmatch_hybrid", "resmatch_acrt"),
        ("λ/λ beats A/A", "resmatch_acrt", "resmatch_acrt_inner_a_outer_a"),
        ("λ/λ beats λ/A", "resmatch_acrt", "resmatch_acrt_inner_lambda_outer_a"),
        ("λ/λ beats A/λ", "resmatch_acrt", "resmatch_acrt_inner_a_outer_lambda"),
        ("the GDN beats winner-takes-all", "gdn", "gdn_wta"),
        ("the confidence refinement improves the GDN's pipeline", "gdn_cr", "gdn"),
    ]
    lines = []
    for text, better, worse in claims:
        if better not in stats or worse not in stats:
            lines.append(f"- *{text}*: not measured (a row is missing).")
            continue
        a, b = stats[better], stats[worse]
        wins = sum(a["per_seed"][s] < b["per_seed"][s] for s in a["per_seed"] if s in b["per_seed"])
        common = len(set(a["per_seed"]) & set(b["per_seed"]))
        # every row and seed trains on the same examples; a seed's rows differ only in architecture and draw
        verdict = "holds" if wins == common else ("does not hold" if wins == 0 else "not resolved")
        lines.append(f"- *{text}*: **{verdict}** here ({a['mean']:.2f} vs {b['mean']:.2f} % mean bad-2; better in "
                     f"{wins} of {common} seeds).")
    return lines


def report(workdir: Path, out: Path) -> str:
    """Write the Markdown report of every finished (row, seed) to ``out`` and return it."""
    found = collect(workdir)
    stats = {name: summarize(pairs) for name, pairs in found.items()}
    epe = {name: summarize(pairs, "epe_all") for name, pairs in found.items()}
    meta: dict[str, float] = {}
    for path in (workdir / "results").glob("*.meta.json"):
        meta[path.name.removesuffix(".meta.json")] = float(json.loads(path.read_text())["seconds"])
    lines = [HEADER.strip(), ""]
    sections = {"fast": FAST_TEXT, "accurate": ACRT_TEXT, "table3": TABLE3_TEXT, "gdn": GDN_TEXT}
    for table, text in sections.items():
        lines += [text.strip(), "", "| row | mean bad-2 (%) ± std over seeds | per seed | mean EPE (px) | paper |",
                  "|---|---:|---|---:|---|"]
        for row in ROWS:
            if row.table != table:
                continue
            summary = stats.get(row.name)
            e = epe.get(row.name)
            lines.append(f"| {row.label} | {_cell(summary)} | {_seeds(summary)} | "
                         f"{'' if e is None else format(e['mean'], '.3f')} | {row.paper} |")
        lines.append("")
    lines += ["## What holds at this scale", "", *verdicts(stats), ""]
    lines += ["## Per pair (mean bad-2 over seeds, %)", "", "| row | " + " | ".join(HELD_OUT) + " |",
              "|---|" + "---:|" * len(HELD_OUT)]
    for row in ROWS:
        if row.name not in found:
            continue
        seeds = found[row.name]
        cells = [_mean([next(float(p["bad2_all"]) for p in pairs if p["id"] == pid) for pairs in seeds.values()])
                 for pid in HELD_OUT]
        lines.append(f"| {row.label} | " + " | ".join(f"{c:.2f}" for c in cells) + " |")
    names = textwrap.wrap(", ".join(row.config for row in ROWS if row.config), width=110)
    commands = COMMANDS_TEXT.strip().replace("(ROW_NAMES)", "\n".join(["one of:", *("#   " + n for n in names)]))
    lines += ["", "## Commands", "", commands, ""]
    if meta:
        total = sum(meta.values()) / 60
        lines += [f"Wall time of the run that wrote this report: {total:.0f} job-minutes "
                  f"(train + score, summed over the jobs).", ""]
    text = "\n".join(lines)
    if out.is_file():  # sections other reports append after KEPT_MARKER stay
        previous = out.read_text()
        if KEPT_MARKER in previous:
            text += "\n" + previous[previous.index(KEPT_MARKER):]
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(out)
    (workdir / "summary.json").write_text(json.dumps(stats, indent=1))
    return text


#: Text of docs/ablation.md from this line on is written by other experiments and kept by :func:`report`.
KEPT_MARKER = "<!-- kept by experiments/ablation.py report -->"

HEADER = """
# Ablation at CPU scale

This page is written by `python experiments/ablation.py report` from the runs of
`python experiments/ablation.py run --seeds 1 2 3 --jobs 2`; re-running both reproduces it (thread counts aside). The
seed (`--seed_everything`) draws the networks' initial weights; the patch pairs, their order and their augmentation
come from the data module's own fixed seed (`data.seed`, 42), so every row and seed trains on the same examples in
the same order and the spread below is the initialisation's.

**Setup.** Every matching network trains on the same patch pairs of the ten Middlebury pairs of `../shared/realdata`
outside the held-out split (mb2001 sawtooth / barn1 / barn2 / bull / poster, mb2003 teddy, mb2005h art / books /
dolls, mb2014q motorcycle), gray input, for **1500 Adam steps of 64 positions** (192 k examples, positive and
negative: equal training examples per architecture), and is scored by its last checkpoint (no model selection) on
the five **held-out** pairs mb2005h laundry / moebius / reindeer, mb2006h cloth3 / wood2 through the whole
Middlebury post-processing (variant "ours": both views, SGM, left-right check, interpolation, sub-pixel, median,
gated Gaussian). Numbers are bad-2 in % of all ground-truth pixels (these pairs carry no occlusion mask), mean over
the five pairs, then mean ± sample standard deviation over three seeds.

**Scale.** 32 feature maps (the paper: 112), decision networks of 2 hidden layers × 128 units (the paper: 3-5 ×
384), 192 k training examples (the paper: 14 epochs of KITTI or Middlebury, tens of millions), Adam at 0.001 (the
paper: SGD at 0.003 with momentum, with which both accurate heads stayed at the BCE plateau, loss 0.693, for all the
steps tried: 200 for λ-ResMatch, 600 for MC-CNN, also at lr 0.02). Differences of a few tenths of a point between
rows are within the seed spread. A claim "holds" below when the row is better in every seed, "does not hold" when it
is better in none, and is "not resolved" otherwise. The paper column gives the paper's validation errors (Middlebury
"MB" bad-2 at full resolution; the GDN was not run on Middlebury there, so its rows quote KITTI 2015): other data,
other scale, given only to name the claim each row tests.
"""

FAST_TEXT = """
## Fast networks (the paper's component table): the Middlebury fast pipeline, held-out pairs at their size on disk

`configs/ablation/test_fast.yaml` (max disparity 128). MC-CNN fast: 5 convolutions; λ-ResMatch fast: 5 [scaling
convolution + inner λ-block] stacks; both a normalised dot product trained with the hinge loss (margin 0.2). For
scale: the CNES MC-CNN fast weights (64 maps, trained on the whole Middlebury training set) score 8.10 % on the
same pairs through the same post-processing (`configs/mb_mccnn_fast.yaml`, docs/training.md).
"""

ACRT_TEXT = """
## Accurate networks and the hybrid loss: the Middlebury accurate pipeline, held-out pairs halved

`configs/ablation/test_acrt.yaml`: the decision network runs over every pixel and disparity, so the pairs are halved
by the data module (a quarter of the full size, max disparity 64) and the disparities upsampled ×2 and scored
against the ground truth on disk (as the MiddEval3 SDK scores half-resolution results): these numbers are not
comparable with the fast table. CBCA (L 14, τ 0.02, 2 + 16 passes) and SGM with the Middlebury accurate values.

The first three rows use the reference code's Torch-7 initialisation, which shrinks the signal at every layer of
MC-CNN's plain stack (first-layer gradients around 1e-4 at the start; under SGD it stays on the BCE plateau). The
two "He initialisation" rows (`--model.weight_init he`, docs/training.md) are not in the paper: they check that the
gap between the towers is not the initialisation's. He et al.'s variance 2 / fan_in is derived for plain ReLU
stacks; in a residual tower every λ / identity sum adds the branch's variance to its input's, so the λ-ResMatch
row with it shows how that tower copes with a too large start.
"""

TABLE3_TEXT = """
## Shortcut choices (Table 3 of the paper): λ-ResMatch accurate tower, BCE, same pipeline as the accurate table

The rows vary the inner and outer shortcuts of the λ/λ network above (A = identity, the plain residual shortcut).
Not run in this budget: ResNet(A), ResNet λ, RoR(A, C), RoR(λ, λC) (their full-size configs are in
`configs/matching/resmatch_acrt_kitti2015_*.yaml`; add rows to `experiments/ablation.py` to run them); Highway and
DenseNet are not expressible by the shortcut options (docs/training.md).
"""

GDN_TEXT = """
## Global Disparity Network (the paper's component table): λ-ResMatch fast volumes, Middlebury fast pipeline

For each seed a GDN (D = 128, reflective confidence loss, 1500 SGD steps of 128 cost patches) trains on the 9×9×D
cost patches of that seed's λ-ResMatch fast network after SGM (the eleven training pairs of
`configs/gdn_realdata.yaml`: the ten above plus ETH3D terrace), then replaces winner-takes-all in the fast pipeline,
with the confidence clause of the left-right check off (τ2 = 2) and on (the paper's τ2 = 0.7 / τ3 = 0.1).
"""

COMMANDS_TEXT = """
Each row and seed `S` (`experiments/ablation.py run` issues exactly these, one job per row and seed):

```bash
# a matching network row <row> (ROW_NAMES)
stereo-lightning fit --config configs/ablation/base.yaml --config configs/ablation/<row>.yaml --seed_everything S \\
  --trainer.logger.init_args.save_dir=outputs/ablation/logs --trainer.logger.init_args.name=<row> \\
  --trainer.logger.init_args.version=seedS
stereo-lightning test --config configs/ablation/<test_fast|test_acrt>.yaml \\
  --model.checkpoint=outputs/ablation/logs/<row>/seedS/checkpoints/last.ckpt \\
  --model.results_file=outputs/ablation/results/<row>_seedS.json
# the GDN rows, on the λ-ResMatch fast network of the same seed (M its last.ckpt, G the GDN's)
stereo-lightning fit --config configs/ablation/gdn.yaml --data.matching=M --seed_everything S \\
  --data.cache_dir=outputs/ablation/cost_patches --trainer.logger.init_args.name=gdn ...
stereo-lightning test --config configs/ablation/test_fast.yaml --model.checkpoint=M                        # WTA
stereo-lightning test --config configs/ablation/test_fast.yaml --model.checkpoint=M --model.gdn_checkpoint=G \\
  --model.pipeline.init_args.tau_confidence=2.0                                                          # GDN
stereo-lightning test --config configs/ablation/test_fast.yaml --model.checkpoint=M --model.gdn_checkpoint=G  # + CR
```
"""


def main(argv: list[str] | None = None) -> None:
    """Command line: ``run`` (train + score the missing rows) and ``report`` (write the Markdown)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("command", choices=("run", "report", "all"))
    parser.add_argument("--workdir", type=Path, default=Path("outputs/ablation"))
    parser.add_argument("--out", type=Path, default=Path("docs/ablation.md"))
    parser.add_argument("--rows", nargs="+", default=[row.name for row in ROWS], choices=[row.name for row in ROWS])
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--jobs", type=int, default=1, help="jobs at once (threads split between them)")
    parser.add_argument("--threads", type=int, default=None, help="threads per job (default: the cores split)")
    parser.add_argument("--steps", type=int, default=None, help="training steps (default: the configs' 1500)")
    parser.add_argument("--gdn-steps", type=int, default=None, help="GDN steps (default: gdn.yaml's 1500)")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    if args.command in ("run", "all"):
        run(args.workdir, plan(args.workdir, args.rows, args.seeds, args.steps, args.gdn_steps), args.jobs,
            args.threads)
    if args.command in ("report", "all"):
        print(report(args.workdir, args.out))


if __name__ == "__main__":
    main()
