"""bench/paper_comparison.py (the end of `make paper`) on tiny stand-ins for
the paper's studies: it writes every section, its numbers are the files'
numbers, and a study that has not run is reported as such."""
from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import h5py

from railquake.master import sweep
from railquake.master.report import write_report
from railquake.master.run import execute
from railquake.master.scenario import load
from railquake.master.study_report import write_study_report

ROOT = Path(__file__).resolve().parent.parent
TINY = ROOT / "tests" / "data" / "tiny.toml"


def _module():
    spec = importlib.util.spec_from_file_location("paper_comparison",
                                                  ROOT / "bench" / "paper_comparison.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_paper_comparison_reads_the_studies(tmp_path):
    res = tmp_path / "paper"
    res.mkdir()
    execute(load(TINY), "all", "monolithic", res / "pem_mcm.h5", workers=1, progress=False)
    write_report(res / "pem_mcm.h5", res / "pem_mcm_report")
    sweep.run_sweep(load(TINY), [sweep.parse_set("train.speed_kmh=250,300")], res / "speeds",
                    "pem", "monolithic", workers=1, progress=False, log=lambda *a: None)
    write_study_report(res / "speeds", res / "speeds" / "report")
    (res / "times.txt").write_text("commit abc1234\nspeeds 10\nspeeds 5\n")
    (res / "notes.md").write_text("Run on a shared machine.\n")

    doc = tmp_path / "docs" / "paper_comparison.md"
    text = _module().write(res, doc, tmp_path / "docs" / "figures" / "paper")

    assert doc.read_text() == text
    for head in ("Sec. 7.2", "Sec. 7.3", "Sec. 7.4", "Sec. 7.5", "What we know"):
        assert f"## {head}" in text
    assert "| speeds | `abc1234` | 2 of 2 cases" in text
    assert "| 0.00417 |" in text  # 10 + 5 s of wall time, in hours
    assert "`irregularity_only/` was not run." in text and "Run on a shared machine." in text
    with h5py.File(res / "pem_mcm.h5", "r") as f:  # the numbers are the file's
        sd = float(f["channels/girder_mid_lateral_acc/sd"][:].max())
        mcm = float(f["mcm/girder_mid_lateral_acc"].attrs["sd_max"])
    assert f"| girder mid lateral acc | {sd:.4g} | {mcm:.4g} |" in text
    figs = list((tmp_path / "docs" / "figures" / "paper").glob("*.png"))
    assert figs and all(f"figures/paper/{p.name}" in text for p in figs)

    # --keep: a later run of one study replaces its sections, the others stay
    # verbatim from the document with the commit they were made at
    later = tmp_path / "later"
    shutil.copytree(res / "speeds", later / "speeds")
    (later / "times.txt").write_text("commit def5678\nspeeds 7\n")
    mod = _module()
    new = mod.write(later, doc, tmp_path / "docs" / "figures" / "paper", keep=True)
    old_blocks, new_blocks = mod.sections(text), mod.sections(new)
    for head in ("## Sec. 7.2", "## Sec. 7.3"):
        old_head = next(h for h in old_blocks if h.startswith(head))
        assert old_head in new_blocks and old_blocks[old_head] == new_blocks[old_head]
    assert "| pem_mcm | `abc1234` | complete;" in new
    assert "| speeds | `def5678` | 2 of 2 cases" in new
    assert "Kept from the previous version of this document" in new and "pem_mcm" in new
    assert "| irregularity_only | - | not run |" in new  # not run then either: not kept
    bare = mod.write(later, tmp_path / "bare.md", tmp_path / "figs")  # without --keep
    assert "`pem_mcm.h5` is missing or not complete" in bare

