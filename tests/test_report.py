"""The report of Hotrod.txt: every section and figure, images that decode to PNGs of the documented size,
tables that carry the worksheet's and the fit's numbers; the markdown variant; the CLI contract."""

from __future__ import annotations

import base64
import json
import re
import shutil
import struct
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest

from hotrod_nlp.cli import main
from hotrod_nlp.report import SECTIONS

# Pixel sizes documented in docs/cli.md (figure inches x 100 dpi); written here literally, not read from the module.
EXPECTED_PIXELS = {
    "data_model": (1000, 650),
    "residuals": (1000, 800),
    "validation": (1000, 600),
    "closed_loop": (1000, 650),
    "finding": (600, 320),
}
# The residual test ids of hotrod_nlp.diagnosis.residuals.residual_findings (its docstring), each with an evidence plot.
FINDING_IDS = ("resolution", "noise", "noise_floor", "autocorrelation", "cross_correlation", "pv_level",
               "cv_level", "direction", "reversals", "trend")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_size(data: bytes) -> tuple[int, int]:
    """Width and height from a PNG's IHDR chunk (PNG spec, sec. 11.2.2)."""
    assert data[:8] == PNG_MAGIC, "not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


class ReportParser(HTMLParser):
    """Collects section ids, <img> tags and the text of every table cell."""

    def __init__(self):
        super().__init__()
        self.sections, self.images, self.cells, self._cell = [], [], [], None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "section":
            self.sections.append(a.get("id"))
        elif tag == "img":
            self.images.append(a)
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.cells.append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def parse_report(path: Path) -> ReportParser:
    p = ReportParser()
    p.feed(path.read_text(encoding="utf-8"))
    p.close()
    return p


def expected_size(name: str) -> tuple[int, int]:
    return EXPECTED_PIXELS["finding" if name.startswith("finding_") else name]


def check_html_report(path: Path, expected_figures: set[str]) -> ReportParser:
    """Every section, every expected figure embedded as a data: URI decoding to a PNG of the documented size."""
    p = parse_report(path)
    assert p.sections == list(SECTIONS)
    seen = {}
    for img in p.images:
        src = img["src"]
        assert src.startswith("data:image/png;base64,"), "images must be embedded (self-contained HTML)"
        data = base64.b64decode(src.split(",", 1)[1], validate=True)
        w, h = png_size(data)
        assert (int(img["width"]), int(img["height"])) == (w, h)
        assert len(data) > 5000, "a figure this size with plotted data is several kB"
        seen[data] = (w, h)
    names = {f.stem for f in path.parent.glob("*.png")}
    assert names == expected_figures
    for name in expected_figures:
        data = (path.parent / f"{name}.png").read_bytes()
        assert png_size(data) == expected_size(name)
        assert data in seen, f"{name}.png is not the embedded image"
    assert len(p.images) == len(expected_figures)
    return p


ALL_FIGURES = {"data_model", "residuals", "validation", "closed_loop"} | {f"finding_{t}" for t in FINDING_IDS}


@pytest.fixture(scope="module")
def hotrod_reports(hotrod_log, tmp_path_factory):
    """The pipeline once on Hotrod.txt, written as HTML and as markdown from the same figures."""
    import dataclasses

    from hotrod_nlp.diagnosis.diagnose import diagnose
    from hotrod_nlp.workflows.pipeline import analyse
    from hotrod_nlp.report import make_figures, write_report

    # The pipeline as hotrod report runs it, except that the diagnosis fits only the best-ranked candidate:
    # on Hotrod.txt the full diagnosis spends minutes in the extra_lag fit, too long for the default suite.
    analysis = analyse(hotrod_log, diagnose=False)
    analysis = dataclasses.replace(analysis, diagnosis=diagnose(hotrod_log, baseline=analysis.fit, max_fits=1))
    figures = make_figures(analysis)
    html_dir = tmp_path_factory.mktemp("hotrod_html")
    md_dir = tmp_path_factory.mktemp("hotrod_md")
    html = write_report(analysis, html_dir, format="html", figures=figures)
    md = write_report(analysis, md_dir, format="md", figures=figures)
    return analysis, html, md


def test_hotrod_html_report_has_every_section_and_figure(hotrod_reports):
    analysis, html, _ = hotrod_reports
    assert analysis.errors == {}, analysis.errors
    p = check_html_report(Path(html.path), ALL_FIGURES)
    assert html.sections == SECTIONS
    cells = p.cells
    # the seed worksheet as printed (../shared/seed/hotrod_sysid_worksheet.txt): ISE 0.261285, G 3.77666,
    # RS500 Kc 7.085543 -- the report shows them to 7 significant digits
    assert "0.261285" in " ".join(cells)
    assert "3.77666" in " ".join(cells)
    assert "7.085543" in " ".join(cells)


def test_hotrod_report_tables_carry_the_fit(hotrod_reports):
    analysis, html, _ = hotrod_reports
    cells = parse_report(Path(html.path)).cells
    fit = analysis.fit
    # parameters table: "name, value, stderr, ..." rows; the value printed to 6 significant digits
    for name in ("gain", "tau1", "tau2", "ambient", "dead_time"):
        i = cells.index(name)
        assert float(cells[i + 1]) == pytest.approx(fit.params[name], rel=1e-5)
    # the tuned PID row (Kc, Ti, Td to 5 significant digits) and the RS500 gain, independently recomputed:
    # RS500 Kc = Kc * (500/16384) * (16384/100) = 5 Kc (issue 2, item 8)
    pid = analysis.tuning.pid
    i = cells.index(analysis.tuning.best.name)  # the tuned row is named after its family ("optimised IMC tc", ...)
    assert float(cells[i + 2]) == pytest.approx(pid.kc, rel=1e-4)
    assert float(cells[i + 3]) == pytest.approx(pid.ti_min, rel=1e-4)
    j = cells.index("Kc (unitless)")
    assert float(cells[j + 1]) == pytest.approx(5.0 * pid.kc, rel=1e-5)


def test_hotrod_markdown_report_links_the_same_figures(hotrod_reports):
    _, _, md = hotrod_reports
    path = Path(md.path)
    assert path.name == "report.md" and md.format == "md"
    text = path.read_text(encoding="utf-8")
    for section in SECTIONS:
        assert f'<a id="{section}"></a>' in text
    links = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", text)
    assert {Path(link).stem for link in links} == ALL_FIGURES
    for link in links:
        data = (path.parent / link).read_bytes()
        assert png_size(data) == expected_size(Path(link).stem)
    assert "0.261285" in text  # the worksheet's ISE, as in the HTML


def test_report_renders_in_headless_chromium(hotrod_reports, tmp_path):
    exe = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)
    if exe is None:
        pytest.skip("Chromium is not installed (the test never installs it); the HTML is checked by html.parser")
    _, html, _ = hotrod_reports
    shot = tmp_path / "report.png"
    # no network on CI machines: keep Chromium from trying (its refused connections are noise)
    quiet = ["--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}"]
    run = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", *quiet, f"--screenshot={shot}",
                          "--window-size=1200,3000", Path(html.path).as_uri()],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    # the screenshot is the window size asked for
    assert png_size(shot.read_bytes()) == (1200, 3000)
    dom = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", *quiet, "--dump-dom",
                          Path(html.path).as_uri()],
                         capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0
    assert all(f'id="{s}"' in dom.stdout for s in SECTIONS)


# ----------------------------------------------------------------------------- CLI contract (small, fast log)


@pytest.fixture(scope="module")
def step_log_file(tmp_path_factory):
    """A Hot-Rod-like step test from the virtual plant, as a TSV file like Hotrod.txt."""
    from problems.plant import demo_step_log

    log, _ = demo_step_log(seed=3)
    path = tmp_path_factory.mktemp("steplog") / "step.txt"
    rows = ['"time"\t"CO"\t"PV"'] + [f"{t:g}\t{c:g}\t{p:g}" for t, c, p in zip(log.time, log.cv, log.pv)]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_report_cli_json_and_markdown(step_log_file, tmp_path, capsys):
    out = tmp_path / "rep"
    code = main(["report", str(step_log_file), "-o", str(out), "--format", "md", "--no-diagnose", "--json"])
    captured = capsys.readouterr()
    assert code == 0
    doc = json.loads(captured.out)  # nothing but JSON on stdout
    assert set(doc) >= {"report", "figures", "format", "sections"}
    assert doc["format"] == "md" and doc["report"] == str(out / "report.md")
    assert doc["sections"] == list(SECTIONS)
    # without the diagnosis: data, residuals and closed loop figures only, and the report says why
    assert {Path(f).stem for f in doc["figures"]} == {"data_model", "residuals", "closed_loop"}
    for f in doc["figures"]:
        assert png_size(Path(f).read_bytes()) == expected_size(Path(f).stem)
    assert captured.err == ""  # --json implies no progress
    assert "Not available: the diagnosis stage did not run" in Path(doc["report"]).read_text(encoding="utf-8")


def test_report_cli_prints_path_and_progress(step_log_file, tmp_path, capsys):
    out = tmp_path / "rep"
    code = main(["report", str(step_log_file), "-o", str(out), "--no-diagnose"])
    captured = capsys.readouterr()
    assert code == 0
    assert captured.out.strip() == str(out / "report.html")
    assert "[hotrod report]" in captured.err
    p = check_html_report(out / "report.html", {"data_model", "residuals", "closed_loop"})
    assert p.sections == list(SECTIONS)


@pytest.mark.slow
def test_report_cli_quiet_is_silent(step_log_file, tmp_path, capsys):
    """Slow (a third run of the report pipeline on the step log, ~3 s of CPU).  Covered by default:
    test_demo.py::test_demo_exits_zero_quietly (``hotrod demo --quiet``: the same run_report and progress
    writer, exit 0 and nothing on stderr) and test_report_cli_json_and_markdown (``hotrod report --json``
    implies no progress: stderr empty, exit 0)."""
    code = main(["report", str(step_log_file), "-o", str(tmp_path / "q"), "--no-diagnose", "--quiet",
                 "--no-validation"])
    captured = capsys.readouterr()
    assert code == 0 and captured.err == ""


def test_report_cli_errors_are_one_line(step_log_file, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["report", str(step_log_file), "-o", str(blocker), "--no-diagnose", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not a folder" in err
    bad = tmp_path / "bad.txt"
    bad.write_text("time\tCO\tPV\n0\t10\t100\n1\tten\t101\n")
    assert main(["report", str(bad), "-o", str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.txt" in err
    assert main(["report", str(step_log_file), "-o", str(tmp_path / "r2"), "--cv-limits", "50", "10"]) == 2
    assert "--cv-limits" in capsys.readouterr().err


# ---- issue 11: a part that fails is shown as failed, in place, escaped; the rest is rendered -----------------

def test_a_failed_figure_and_overview_render_in_place(hotrod_reports, monkeypatch):
    from hotrod_nlp.report import render
    from hotrod_nlp.report.canvas import failed_figure
    from hotrod_nlp.report.tables import make_tables

    analysis, _, _ = hotrod_reports
    reason = "failed: ValueError: cannot reshape array of size 0 into shape <1e12>"
    figures = (failed_figure("residuals", "residuals", "Residuals", reason),)
    tables = make_tables(analysis)

    def broken(_analysis):
        raise MemoryError("Unable to allocate 16.8 TiB")

    monkeypatch.setattr(render, "overview_paragraphs", broken)
    page = render.render_html(analysis, figures, tables, "t")
    # the failure is in the figure's place, HTML-escaped, and no image stands for it
    assert f'<p class="note fail" id="fig-residuals">Figure Residuals {reason.replace("<", "&lt;").replace(">", "&gt;")}</p>' in page
    assert "<img" not in page
    assert "<p>Overview failed: MemoryError: Unable to allocate 16.8 TiB</p>" in page
    # every section is still there, with the tables that did not fail (the fit's MSE of the Hot Rod,
    # 0.1936 as the fit test and docs/fit.md state it)
    p = ReportParser()
    p.feed(page)
    assert p.sections == list(SECTIONS)
    assert "MSE 0.1936 over 1318 samples" in page
    md = render.render_md(analysis, figures, tables, "t")
    assert f"Figure Residuals {reason}" in md and "](residuals.png)" not in md


@pytest.mark.slow
def test_report_experiment_shows_what_would_tell_the_causes_apart(hotrod_path, tmp_path):
    # issue 14, item 3: the Hot Rod's diagnosis cannot tell extra_lag from ambient_drift, so --experiment adds
    # the designed schedule's figure to the diagnosis section and its predicted separation to the candidates'
    # note; the design beats the textbook staircase on the predicted separation (docs/experiment.md: the design
    # starts from the staircases and keeps the best, so it is never below them)
    from hotrod_nlp.cli import main

    out = tmp_path / "report"
    assert main(["report", str(hotrod_path), "-o", str(out), "--format", "md", "--quiet", "--experiment"]) == 0
    assert (out / "experiment.png").is_file()
    text = (out / "report.md").read_text(encoding="utf-8")
    m = re.search(r"smallest predicted separation ([0-9.e+-]+) x the noise floor against ([0-9.e+-]+) for the "
                  r"textbook staircase", text)
    assert m is not None
    assert float(m.group(1)) >= float(m.group(2))
