"""experiments/ablation.py report keeps the sections other experiments append to docs/ablation.md."""

from __future__ import annotations

from pathlib import Path

from tests.tools.test_ablation import _write_results, ablation


def test_report_keeps_the_text_after_the_marker(tmp_path: Path) -> None:
    _write_results(tmp_path, "mccnn_fast", 1, [10.0] * 5)
    out = tmp_path / "ablation.md"
    kept = f"{ablation.KEPT_MARKER}\n\n## Another experiment\n\nits table\n"
    out.write_text("an older report\n\n" + kept)
    text = ablation.report(tmp_path, out)
    assert out.read_text() == text
    assert text.endswith(kept) and text.count(ablation.KEPT_MARKER) == 1
    assert "an older report" not in text and "| MC-CNN fast | 10.00" in text
    out.write_text("a report without the marker\n")
    assert ablation.KEPT_MARKER not in ablation.report(tmp_path, out)
