"""The trend-log loader: the real Hot Rod log, every supported format, the Log API, and fuzzing."""

from __future__ import annotations

import ast
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hotrod_nlp.io import (JITTER_TOLERANCE, Log, log_from_arrays, read_log, read_log_segments, read_long_log,
                           require_excitation, require_rows)
from hotrod_nlp.errors import LogError
from hotrod_nlp.io.quoting import QUOTE_LIMIT, quote
from hotrod_nlp.io.readers import PROGRESS_MIN_BYTES
from hotrod_nlp.io.table import _split_rows, cells_of

# A small reference record with fractional values; every format below encodes exactly these numbers.
T = np.arange(8.0)
CV = np.array([10, 10, 10, 80, 80, 80, 80, 80], dtype=float)
PV = np.array([114.0, 114.0, 114.25, 115.5, 121.75, 134.0, 150.5, 169.0])


def _rows(sep=",", decimal=".", time=None):
    out = []
    for i in range(T.size):
        numbers = [f"{T[i]:g}"] if time is None else []
        numbers += [f"{CV[i]:g}", f"{PV[i]:g}"]
        cells = ([] if time is None else [time[i]]) + [x.replace(".", decimal) for x in numbers]
        out.append(sep.join(cells))
    return out


def _file(tmp_path, name, text, encoding="utf-8"):
    path = tmp_path / name
    path.write_bytes(text.encode(encoding))
    return path


def _same(log, cv=CV, pv=PV, time=T):
    np.testing.assert_allclose(log.time, time, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(log.cv, cv)
    np.testing.assert_array_equal(log.pv, pv)


# --- the real log -------------------------------------------------------------------------------


def test_hotrod_facts(hotrod_log):
    # Issue 2 states: 1318 samples at 1 s, CO 10 -> 80 % at t = 86 s, PV 114 -> 378 °F, header "time" "CO" "PV".
    log = hotrod_log
    assert log.n == 1318 and len(log) == 1318
    assert log.sample_period == pytest.approx(1.0, abs=1e-12)
    assert log.names == ("time", "CO", "PV")
    change = np.flatnonzero(np.diff(log.cv)) + 1
    assert change.tolist() == [86]                     # one step, at row 86
    assert log.time[86] == pytest.approx(86.0, abs=1e-12)
    assert (log.cv[0], log.cv[-1]) == (10.0, 80.0)
    assert (log.pv[0], log.pv[-1]) == (114.0, 378.0)
    assert log.time[0] == 0.0 and log.time[-1] == pytest.approx(1317.0, abs=1e-12)
    assert log.notes == ()                              # nothing repaired in the clean file
    np.testing.assert_array_equal(log.pv, np.round(log.pv))  # whole degrees


def test_hotrod_arrays_read_only(hotrod_log):
    with pytest.raises(ValueError):
        hotrod_log.pv[0] = 0.0


# --- formats --------------------------------------------------------------------------------------


def test_csv(tmp_path):
    _same(read_log(_file(tmp_path, "a.csv", "time,CO,PV\n" + "\n".join(_rows()) + "\n")))


def test_hotrod_style_tsv_quoted_header_crlf(tmp_path):
    text = '"time"\t"CO"\t"PV"\r\n' + "\r\n".join(_rows("\t")) + "\r\n"
    log = read_log(_file(tmp_path, "a.txt", text))
    _same(log)
    assert log.names == ("time", "CO", "PV")


def test_semicolon_decimal_comma(tmp_path):
    text = "time;CO;PV\n" + "\n".join(_rows(";", ",")) + "\n"
    log = read_log(_file(tmp_path, "a.csv", text))
    _same(log)
    assert any("decimal commas" in n for n in log.notes)


def test_tab_decimal_comma(tmp_path):
    _same(read_log(_file(tmp_path, "a.tsv", "time\tCO\tPV\n" + "\n".join(_rows("\t", ",")))))


def test_whitespace_separated(tmp_path):
    _same(read_log(_file(tmp_path, "a.dat", "time   CO   PV\n" + "\n".join(_rows("   ")))))


def test_bom_and_padded_quoted_header(tmp_path):
    text = '\ufeff " Time " , "Output" ,  Temperature  \r\n' + "\r\n".join(_rows(" , "))
    log = read_log(_file(tmp_path, "a.csv", text))
    _same(log)
    assert log.names == ("Time", "Output", "Temperature")


def test_utf16_with_bom(tmp_path):
    text = "\ufefftime,CV,PV\n" + "\n".join(_rows())
    _same(read_log(_file(tmp_path, "a.csv", text, encoding="utf-16-le")))


@pytest.mark.parametrize("time_name", ["time", "t", "sec", "Seconds", "TIMESTAMP"])
@pytest.mark.parametrize("cv_name", ["CV", "co", "OP", "MV", "out", "Output"])
@pytest.mark.parametrize("pv_name", ["PV", "Temp", "temperature"])
def test_aliases(tmp_path, time_name, cv_name, pv_name):
    log = read_log(_file(tmp_path, "a.csv", f"{pv_name},{time_name},x,{cv_name}\n" +
                         "\n".join(f"{p:g},{t:g},0,{c:g}" for t, c, p in zip(T, CV, PV))))
    _same(log)
    assert log.names == (time_name, cv_name, pv_name)


def test_columns_by_name_and_index(tmp_path):
    path = _file(tmp_path, "a.csv", "a,b,c,d\n" + "\n".join(f"{c:g},9,{t:g},{p:g}" for t, c, p in zip(T, CV, PV)))
    _same(read_log(path, time="C", cv=0, pv="d"))
    _same(read_log(path, time=2, cv="a", pv=3))


def test_headerless_by_index(tmp_path):
    log = read_log(_file(tmp_path, "a.csv", "\n".join(_rows())), time=0, cv=1, pv=2)
    _same(log)
    assert log.names == ("[0]", "[1]", "[2]")


def test_units_from_header_and_ms(tmp_path):
    text = "time (ms),OP [%],PV (°F)\n" + "\n".join(f"{t * 1000:g},{c:g},{p:g}" for t, c, p in zip(T, CV, PV))
    log = read_log(_file(tmp_path, "a.csv", text))
    _same(log)
    assert log.units == {"time": "s", "cv": "%", "pv": "°F"}


def test_time_unit_option(tmp_path):
    text = "time,CV,PV\n" + "\n".join(f"{t * 1000:g},{c:g},{p:g}" for t, c, p in zip(T, CV, PV))
    _same(read_log(_file(tmp_path, "a.csv", text), time_unit="ms"))
    _same(read_log(_file(tmp_path, "b.csv", text), time_unit=1e-3))
    # minutes: 1 min per row
    log = read_log(_file(tmp_path, "c.csv", "time,CV,PV\n" + "\n".join(_rows())), time_unit="min")
    np.testing.assert_allclose(log.time, 60.0 * T)


def test_clock_times_past_midnight(tmp_path):
    clock = [f"23:59:{56 + i:02d}" if i < 4 else f"00:00:{i - 4:02d}" for i in range(8)]
    log = read_log(_file(tmp_path, "a.csv", "time,CV,PV\n" + "\n".join(_rows(time=clock))))
    _same(log)
    assert any("midnight" in n for n in log.notes)


def test_iso_datetime_column(tmp_path):
    stamps = [f"2004-09-22T20:37:{51 + i:02d}.250" for i in range(8)]
    log = read_log(_file(tmp_path, "a.csv", "timestamp,CV,PV\n" + "\n".join(_rows(time=stamps))))
    _same(log)
    assert any("2004-09-22 20:37:51.250" in n for n in log.notes)


@pytest.mark.parametrize("offset, shift_h", [("+02:00", 2), ("-05:00", -5), ("+0530", 5.5)])
def test_iso_utc_offsets_are_converted_to_utc(tmp_path, offset, shift_h):
    # Truth: a stamp with offset +h is h hours ahead of UTC; the same instants written in Z (UTC) give
    # the same time axis, values and origin
    base = np.datetime64("2004-09-22T20:37:51")
    local = [str(base + np.timedelta64(int(i * 1000 + shift_h * 3_600_000), "ms")) + offset for i in range(8)]
    utc = [str(base + np.timedelta64(i, "s")) + "Z" for i in range(8)]
    log = read_log(_file(tmp_path, "a.csv", "timestamp,CV,PV\n" + "\n".join(_rows(time=local))))
    _same(log)
    assert any(f"UTC offsets ({offset}) converted to UTC" in n for n in log.notes), log.notes
    assert any("t = 0 at 2004-09-22 20:37:51.000 UTC" in n for n in log.notes), log.notes
    reference = read_log(_file(tmp_path, "z.csv", "timestamp,CV,PV\n" + "\n".join(_rows(time=utc))))
    np.testing.assert_array_equal(log.time, reference.time)


def test_one_quoted_field_header_over_tabs(tmp_path):
    # Truth: the names in the quoted header, in order, over the reference rows (hand-edited Hot Rod export)
    log = read_log(_file(tmp_path, "a.txt", '"time CO   PV"\r\n' + "\r\n".join(_rows("\t")) + "\r\n"))
    _same(log)
    assert log.names == ("time", "CO", "PV")
    assert any("one quoted field" in n for n in log.notes)


def test_one_quoted_field_header_with_the_wrong_count_is_refused(tmp_path):
    # two names over three columns: not split, the header stays one column named 'time CO' (as before
    # issue 15), which is refused as time and CV at once
    with pytest.raises(LogError, match="line 1: the same column 'time CO' was chosen as time and CV"):
        read_log(_file(tmp_path, "a.txt", '"time CO"\n' + "\n".join(_rows("\t")) + "\n"))


def test_quote_caps_and_escapes():
    # Truth: the rules of hotrod_nlp.io.quoting (QUOTE_LIMIT characters as written, Python escapes)
    assert quote("Bad Input") == "'Bad Input'"
    assert quote("a\x00b\tc") == "'a\\x00b\\tc'"
    assert quote("°F") == "'°F'" and quote("°F", ascii_only=True) == "'\\xb0F'"
    assert quote("it's") == "'it\\'s'"
    long = quote("y" * 1000)
    assert long == "'" + "y" * QUOTE_LIMIT + "...' (1000 characters)"
    escaped = quote("\x01" * 100)                      # 4 characters per escape: 20 of them fit
    assert escaped == "'" + "\\x01" * (QUOTE_LIMIT // 4) + "...' (100 characters)"


def test_progress_lines_for_a_large_file(tmp_path):
    # Truth: PROGRESS_MIN_BYTES; a file below it is silent, one above it reports each stage with the path
    small = _file(tmp_path, "small.csv", "time,CO,PV\n" + "\n".join(_rows()) + "\n")
    heard = []
    read_log(small, progress=heard.append)
    assert heard == []
    n = PROGRESS_MIN_BYTES // 12 + 1                      # rows of at least 12 bytes
    big = tmp_path / "big.csv"
    big.write_text("time,CO,PV\n" + "".join(f"{i},{10 + 70 * (i > 100)},{114.0 + (i % 7):.2f}\n" for i in range(n)))
    log = read_log(big, progress=heard.append)
    assert log.n == n
    assert [m.split(": ", 1)[1].rsplit(" (", 1)[0] for m in heard] == [
        f"reading {big.stat().st_size / 2 ** 20:.0f} MB", f"{n} rows split into cells", f"{n} samples read"]
    assert all(m.startswith(str(big)) for m in heard)


def test_separate_date_and_time_columns(tmp_path):
    # crosses midnight between two dates: the date column carries the day
    rows = [("9/22/2004" if i < 3 else "9/23/2004", f"23:59:{57 + i:02d}" if i < 3 else f"00:00:{i - 3:02d}")
            for i in range(8)]
    text = "Date,Time,CV,PV\n" + "\n".join(f"{d},{c},{cv:g},{pv:g}" for (d, c), cv, pv in zip(rows, CV, PV))
    _same(read_log(_file(tmp_path, "a.csv", text)))


def test_rsview_export_exact_stamps(tmp_path):
    header = '"Date","Time","Millitm","Marker","0","Sts_00","1","Sts_01"'
    rows = [f'"9/22/2004","20:38:{i:02d}",250,0,{c:g},0,{p:g},0' for i, (c, p) in enumerate(zip(CV, PV))]
    log = read_log(_file(tmp_path, "a.csv", "\n".join([header] + rows)))
    _same(log)
    assert log.names == ("Time", "0", "1")
    assert any("by position" in n for n in log.notes)


def _worksheet_rows(worksheet_path):
    """The 17 data rows printed at the top of the seed worksheet: (clock, millitm, CV, PV)."""
    rows = []
    for line in worksheet_path.read_text(encoding="utf-8").splitlines():
        m = re.match(r'^(\d+)\t/22/2004"\t(\d\d:\d\d:\d\d)"\t(\d+)\t0\t(\d+)\t0\t(\d+)\t0$', line)
        if m:
            rows.append((m.group(2), int(m.group(3)), float(m.group(4)), float(m.group(5))))
    return rows


def test_worksheet_export_with_millisecond_jitter(tmp_path, worksheet_path):
    rows = _worksheet_rows(worksheet_path)
    assert len(rows) == 17  # the worksheet prints rows 1..17 of its Data matrix
    # The worksheet shows only "/22/2004": the month is cut off by Mathcad's column width; 9 is assumed here
    # (it does not enter any time difference).
    header = "Date\tTime\tMillitm\tMarker\t0\tSts_00\t1\tSts_01"
    text = "\n".join([header] + [f"9/22/2004\t{c}\t{ms}\t0\t{cv:g}\t0\t{pv:g}\t0" for c, ms, cv, pv in rows])
    path = _file(tmp_path, "export.txt", text)
    log = read_log(path)
    assert log.n == 17
    np.testing.assert_array_equal(log.cv, 10.0)   # worksheet column 4
    np.testing.assert_array_equal(log.pv, 114.0)  # worksheet column 6
    # independent truth: the stamps themselves, Time + Millitm, fitted by a straight line
    stamps = np.array([int(c[:2]) * 3600 + int(c[3:5]) * 60 + int(c[6:]) + ms / 1000 for c, ms, _, _ in rows])
    slope = np.polyfit(np.arange(17), stamps, 1)[0]
    assert log.sample_period == pytest.approx(slope, rel=1e-9)
    assert log.sample_period == pytest.approx(1.0, abs=0.01)
    jitter = np.max(np.abs(stamps - stamps[0] - np.polyval(np.polyfit(np.arange(17), stamps - stamps[0], 1),
                                                             np.arange(17))))
    note = next(n for n in log.notes if "jitter" in n)
    assert f"{jitter * 1000:.3g} ms" in note
    assert 0.001 < jitter < JITTER_TOLERANCE  # a few ms, well inside the tolerance
    # a tolerance tighter than the logger's jitter refuses the worksheet's own data
    with pytest.raises(LogError, match="drift|non-uniform"):
        read_log(path, jitter_tolerance=0.001)


def test_mathcad_matrix_display(tmp_path):
    # the way the worksheet prints Data: a line of column indices and a row index in front
    lines = ["\t0\t1\t2", '0\t"time"\t"CV"\t"PV"'] + [f"{i + 1}\t{r.replace(',', chr(9))}" for i, r in enumerate(_rows())]
    log = read_log(_file(tmp_path, "a.txt", "\n".join(lines)))
    _same(log)


def test_long_export_pivot(tmp_path):
    lines = ["Tag,Timestamp,Value"]
    for t, c, p in zip(T, CV, PV):
        lines += [f"TIC101.OP,{t:g},{c:g}", f"TIC101.PV,{t:g},{p:g}", f"FIC7.PV,{t:g},3"]
    log = read_long_log(_file(tmp_path, "a.csv", "\n".join(lines)), cv_tag="TIC101.OP", pv_tag="TIC101.PV")
    _same(log)
    assert log.names == ("Timestamp", "TIC101.OP", "TIC101.PV")
    assert any("8 row(s) of other tags ignored" in n for n in log.notes)


def test_long_export_cv_held_between_its_samples(tmp_path):
    # the CV tag is logged only when it changes (exception reporting): held at its latest value
    lines = ["tag,time,value", "OP,0,10", "OP,3,80"] + [f"PV,{t:g},{p:g}" for t, p in zip(T, PV)]
    log = read_long_log(_file(tmp_path, "a.csv", "\n".join(lines)), cv_tag="op", pv_tag="pv")
    _same(log)
    assert any("held at its latest value" in n for n in log.notes)


# --- gaps, resampling, segments --------------------------------------------------------------------


def test_resample_zoh_cv_nearest_pv(tmp_path):
    # samples at 0, 1, 2.5, 3, 4 s; resampled at 1 s: CV at t = 2 is the value held since t = 1 (10),
    # PV at t = 2 is the nearest sample's, t = 2.5 (0.5 s away, t = 1 is 1 s away): 117, never an
    # interpolated 116 (docs/data.md: the PV keeps its logged values).
    text = "time,CV,PV\n0,10,114\n1,10,114\n2.5,80,117\n3,80,118\n4,80,120\n"
    path = _file(tmp_path, "a.csv", text)
    with pytest.raises(LogError, match="non-uniform"):
        read_log(path)
    log = read_log(path, resample=1.0)
    _same(log, cv=[10, 10, 10, 80, 80], pv=[114, 114, 117, 118, 120], time=[0, 1, 2, 3, 4])


def test_segments(tmp_path):
    text = "time,CV,PV\n" + "\n".join(f"{t:g},10,{100 + t:g}" for t in list(range(5)) + list(range(20, 23)))
    segments = read_log_segments(_file(tmp_path, "a.csv", text), max_gap=3)
    assert [s.n for s in segments] == [5, 3]
    np.testing.assert_array_equal(segments[1].time, [20, 21, 22])
    np.testing.assert_array_equal(segments[1].pv, [120, 121, 122])


def test_masked_first_row_trimmed_with_note(tmp_path):
    text = "time,CV,PV\n0,10,#N/A\n1,10,114\n2,80,115\n3,80,116\n"
    log = read_log(_file(tmp_path, "a.csv", text), mask_bad_cells=True, max_gap=5)
    _same(log, cv=[10, 80, 80], pv=[114, 115, 116], time=[1, 2, 3])
    assert any("first 1 sample(s) dropped" in n for n in log.notes)


# --- the Log object and array constructor ----------------------------------------------------------


def test_log_slice_and_with_arrays():
    log = log_from_arrays(T, CV, PV, names=("t", "OP", "PV"), units={"pv": "°F"}, source="x.csv")
    part = log.slice(2, 6)
    _same(part, cv=CV[2:6], pv=PV[2:6], time=T[2:6])
    assert part.names == ("t", "OP", "PV") and part.units["pv"] == "°F" and part.source == "x.csv"
    assert "sliced" in part.notes[-1]
    assert log.slice(-3).n == 3
    with pytest.raises(LogError):
        log.slice(5, 6)  # one sample is not a log
    doubled = log.with_arrays(pv=2 * PV)
    np.testing.assert_array_equal(doubled.pv, 2 * PV)
    np.testing.assert_array_equal(doubled.cv, CV)
    np.testing.assert_array_equal(log.pv, PV)  # the original is untouched
    with pytest.raises(LogError):
        log.with_arrays(cv=CV[:3])
    with pytest.raises(LogError, match="row 2"):
        log.with_arrays(cv=[1, np.nan, 1, 1, 1, 1, 1, 1])


def test_log_is_frozen():
    log = log_from_arrays(T, CV, PV)
    with pytest.raises(AttributeError):
        log.cv = CV
    with pytest.raises(ValueError):
        log.time[0] = 5.0
    assert isinstance(log, Log)
    assert log.sample_period == 1.0 and log.duration == 7.0


@pytest.mark.parametrize("time, cv, pv, row, fragment", [
    ([0, 1, 1, 2], [1, 2, 3, 4], [1, 2, 3, 4], 3, "duplicated time stamp"),
    ([0, 2, 1, 3], [1, 2, 3, 4], [1, 2, 3, 4], 3, "time goes backwards"),
    ([0, 1, 2, 3.5], [1, 2, 3, 4], [1, 2, 3, 4], 4, "non-uniform"),
    ([0, 1, 2, 3], [1, np.inf, 3, 4], [1, 2, 3, 4], 2, "not a finite number"),
    ([0, 1, 2, 3], [1, 2, 3, 4], [1, 2, 3, np.nan], 4, "not a finite number"),
])
def test_log_from_arrays_refuses(time, cv, pv, row, fragment):
    with pytest.raises(LogError) as info:
        log_from_arrays(time, cv, pv)
    assert info.value.row == row
    assert fragment in str(info.value) and f"row {row}" in str(info.value)


def test_log_from_arrays_lengths():
    with pytest.raises(LogError, match="different lengths"):
        log_from_arrays([0, 1, 2], [1, 2], [1, 2, 3])
    with pytest.raises(LogError, match="at least 2"):
        log_from_arrays([0], [1], [1])


def test_require_excitation_and_rows():
    flat = log_from_arrays(T, np.full(8, 40.0), PV, names=("time", "CO", "PV"), source="flat.csv")
    with pytest.raises(LogError) as info:
        require_excitation(flat)
    assert "CV never changes: there is nothing to identify" in str(info.value)
    assert info.value.column == "CO" and info.value.path == "flat.csv"
    require_excitation(log_from_arrays(T, CV, PV))  # a step: no error
    with pytest.raises(LogError) as info:
        require_rows(flat, 20, "T = 19, d = 12")
    assert "needs at least 20 rows, the log has 8" in str(info.value)
    require_rows(flat, 8, "anything")


def test_read_speed_is_not_pandas():
    # the loader must stay light: importing it pulls in neither pandas nor scipy
    import subprocess
    import sys

    code = "import sys, hotrod_nlp.io, hotrod_nlp.diagnosis.checks; print(sorted(m for m in ('pandas','scipy','casadi'," \
           "'cvxpy','matplotlib') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# --- fuzzing -------------------------------------------------------------------------------------------

VALID = ('"time"\t"CO"\t"PV"\r\n' + "\r\n".join(_rows("\t")) + "\r\n").encode()
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _only_log_error(path, **options):
    try:
        log = read_log(path, **options)
    except LogError as exc:
        assert "\n" not in str(exc)
        assert str(exc).isprintable(), "file content is quoted escaped, never raw (issue 15)"
        return None
    assert np.all(np.isfinite(log.time)) and np.all(np.isfinite(log.cv)) and np.all(np.isfinite(log.pv))
    assert np.all(np.diff(log.time) > 0)
    return log


@FUZZ
@given(data=st.binary(max_size=400))
def test_arbitrary_bytes_raise_only_log_error(tmp_path, data):
    path = tmp_path / "fuzz.bin"
    path.write_bytes(data)
    _only_log_error(path)


@FUZZ
@given(edits=st.lists(st.tuples(st.integers(0, len(VALID) - 1), st.sampled_from(
    [b"", b"x", b",", b";", b"\t", b"\n", b"\r", b'"', b"-", b".", b"1", b"9e9", b"nan", b"32767", b"\x00",
     b"\xff", b" ", b"Bad Input"])), min_size=1, max_size=6),
       options=st.sampled_from([{}, {"mask_bad_cells": True, "max_gap": 3}, {"resample": 0.5},
                                {"mask_sentinels": True, "max_gap": 2, "gap": "split"}]))
def test_mutated_valid_file_raises_only_log_error(tmp_path, edits, options):
    data = bytearray(VALID)
    for position, replacement in edits:
        position = min(position, len(data))
        data[position:position + 1] = replacement
    path = tmp_path / "mutated.txt"
    path.write_bytes(bytes(data))
    _only_log_error(path, **options)


@FUZZ
@given(data=st.binary(max_size=300))
def test_arbitrary_bytes_long_reader(tmp_path, data):
    path = tmp_path / "fuzz_long.bin"
    path.write_bytes(b"tag,time,value\n" + data)
    try:
        read_long_log(path, cv_tag="A", pv_tag="B")
    except LogError:
        pass


@pytest.mark.parametrize("delimiter", ["\t", ",", ";", "|"])
def test_fast_row_split_matches_cells_of(delimiter):
    # Truth: cells_of, the general splitter; the fast path for files without quotes must give the same
    # cells, whatever blanks (NBSP, vertical tab, form feed, trailing CR-less spaces) pad them
    pads = ["", " ", "\u00a0", "\x0b", "\x0c", "  \t " if delimiter != "\t" else "  "]
    numbered = [(i + 2, delimiter.join(f"{pads[(i + k) % len(pads)]}{i * 3 + k}.5{pads[(i * k) % len(pads)]}"
                                       for k in range(3))) for i in range(30)]
    expected = [(n, cells_of(line, delimiter)) for n, line in numbered[1:]]
    assert _split_rows(list(numbered), delimiter, True) == expected
    assert _split_rows(list(numbered), delimiter, False) == expected


def test_notes_quote_at_most_the_cap(tmp_path):
    # Truth: QUOTE_LIMIT; a masked 1 MB cell is named in the note by its first characters and its length
    size = 1_000_000
    path = _file(tmp_path, "a.csv", "time,CO,PV\n0,10,114\n1,10," + "x" * size + "\n2,80,116\n3,80,117\n")
    log = read_log(path, mask_bad_cells=True, max_gap=5)
    # PV across the gap from the nearest valid sample, t = 0 and t = 2 equally near: the earlier (114)
    np.testing.assert_allclose(log.pv, [114, 114, 116, 117], rtol=0, atol=1e-12)
    note = next(n for n in log.notes if "masked as gaps" in n)
    assert note.endswith("first on line 3 ('" + "x" * QUOTE_LIMIT + f"...' ({size} characters))")


@settings(max_examples=200, deadline=None)
@given(text=st.text(max_size=200), ascii_only=st.booleans())
def test_quote_is_a_python_literal_of_a_prefix(text, ascii_only):
    # Truth: Python's own parser -- the quoted text is a string literal whose value is the text (or, when
    # cut, a prefix of it), it is printable (ASCII with ascii_only), and it holds at most QUOTE_LIMIT
    # characters between its quotes
    quoted = quote(text, ascii_only=ascii_only)
    body = quoted[1:quoted.rindex("'")]
    cut = body.endswith("...") and quoted.endswith(f" ({len(text)} characters)")
    literal = "'" + (body[:-3] if cut else body) + "'"
    value = ast.literal_eval(literal)
    assert (text.startswith(value) and len(value) < len(text)) if cut else value == text
    assert len(literal) - 2 <= QUOTE_LIMIT
    assert quoted.isprintable() and (quoted.isascii() or not ascii_only)


# ----------------------------------------------------------------------------- cells to numbers (issue 13)

_CELL_TEXT = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.integers(-10 ** 6, 10 ** 6).map(str),
    st.sampled_from(["+.5", "5.", "5.e3", "-007", "1E-3"]),
    st.sampled_from(["nan", "NaN", "-inf", "Infinity", "1_0", "1e+0_5", " 1", "2 ", "\u00a03", "1e999", "1,5",
                     "", "Bad Input", "#N/A", "\u0663.\u0665", "\uff11\uff12", "0x10", "1e", "+", "."]),
)


@settings(max_examples=80, deadline=None)
@given(st.lists(_CELL_TEXT, min_size=1, max_size=12), st.booleans())
def test_numbers_reads_exactly_the_number_cells(cells, mask):
    # Truth: the documented rule of io.cells -- a cell is a value when it is a NUMBER (io.table.NUMBER, decimal
    # point) and finite, its value float(cell); any other cell is refused at its line, or is NaN when masked.
    # The fast path (numpy over the whole column) must agree with it cell by cell (exactly: same float).
    from hotrod_nlp.io.cells import numbers
    from hotrod_nlp.io.table import NUMBER, Table

    table = Table("t.csv", ["v"], [(i + 2, [c]) for i, c in enumerate(cells)], ",", ".", [])
    good = [NUMBER.fullmatch(c) is not None and np.isfinite(float(c)) for c in cells]
    out_of_range = [NUMBER.fullmatch(c) is not None and not np.isfinite(float(c)) for c in cells]
    if all(good):
        values, bad = numbers(table, 0, can_mask=True, mask=mask)
        assert bad is None
        assert values.tolist() == [float(c) for c in cells]  # exact: the same conversion
    elif all(g or o for g, o in zip(good, out_of_range)):
        with pytest.raises(LogError, match="out of the floating-point range"):
            numbers(table, 0, can_mask=True, mask=mask)
    elif mask:
        values, bad = numbers(table, 0, can_mask=True, mask=True)
        assert bad.tolist() == [not g for g in good]
        assert [v for v, g in zip(values.tolist(), good) if g] == [float(c) for c, g in zip(cells, good) if g]
        assert np.isnan(values[~np.array(good)]).all()
    else:
        first = good.index(False)
        with pytest.raises(LogError) as raised:
            numbers(table, 0, can_mask=True, mask=False)
        assert f"line {first + 2}" in str(raised.value)
