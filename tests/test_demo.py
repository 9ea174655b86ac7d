"""``hotrod demo`` end to end: exit 0, the report with every section and figure, the hidden cause named,
the extended model's effect recovered against the plant's ground truth."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hotrod_nlp.cli import main
from test_report import ALL_FIGURES, check_html_report, parse_report  # tests/ is on sys.path (rootdir import)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """The demo once per session (it is the slowest thing the default suite runs)."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("demo") / "report"
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(["demo", "-o", str(out), "--quiet"])
    return code, stdout.getvalue(), stderr.getvalue(), out


@pytest.fixture(scope="module")
def truth():
    from problems.plant import demo_log

    return demo_log(seed=0)[1]


def test_demo_exits_zero_quietly(demo_run):
    code, out, err, folder = demo_run
    assert code == 0, err
    assert err == ""  # --quiet: no progress
    # the folder it wrote is printed
    assert str(folder / "report.html") in out


def test_demo_names_the_hidden_cause(demo_run, truth):
    _, out, _, _ = demo_run
    # the plant's ground truth (plant.demo_plant: quadratic heat loss)
    assert truth["effect"] == "nonlinear_loss"
    hidden = re.search(r"hidden effect:\s+(\w+)", out).group(1)
    named = re.search(r"diagnosis:\s+(\w+)", out).group(1)
    assert hidden == truth["effect"]
    assert named == truth["effect"], out


def test_demo_report_has_every_section_and_figure(demo_run, truth):
    _, _, _, folder = demo_run
    p = check_html_report(folder / "report.html", ALL_FIGURES)
    cells = p.cells
    # the extended model's effect parameter, as the report's parameter table prints it, against the plant's
    # ground truth loss_quadratic = 6e-4 /°F (plant.demo_plant); 5 % covers noise and the fitted lags
    i = cells.index("loss_quadratic")
    assert float(cells[i + 1]) == pytest.approx(truth["loss_quadratic"], rel=0.05)


def test_demo_summary_numbers_match_the_report(demo_run):
    _, out, _, folder = demo_run
    cells = parse_report(folder / "report.html").cells
    # the printed fitted gain (4 significant digits) is the report's table value (6 digits)
    gain_txt = re.search(r"fitted SOPDT:\s+gain ([0-9.]+)", out).group(1)
    i = cells.index("gain")
    assert float(cells[i + 1]) == pytest.approx(float(gain_txt), rel=5e-4)
    # RS500 Kc = 5 x the ideal Kc for the worksheet's 500 °F input span (issue 2, item 8)
    kc = float(re.search(r"tuned PID:\s+Kc ([0-9.e+-]+)", out).group(1))
    rs = float(re.search(r"RS500 PID:\s+Kc ([0-9.e+-]+)", out).group(1))
    assert rs == pytest.approx(5.0 * kc, rel=1e-3)
    assert Path(folder / "report.html").stat().st_size > 100_000  # images embedded
