"""The run report: HTML + PNGs from a synthetic trace and summary, and from a truncated trace."""

import json
import re

import numpy as np
import pytest

from hil.analysis.report import LEG_COLUMNS, ReportError, write_report


def _synthetic_trace(n=400, dt=0.01):
    t = np.arange(n) * dt
    cols = {"time_s": t}
    for a, k in zip("xyz", (1.0, 2.0, 0.5)):
        cols[f"felt_vehicle_f_{a}_mps2"] = np.sin(k * t)
        cols[f"felt_platform_f_{a}_mps2"] = 0.8 * np.sin(k * t - 0.1)
        cols[f"felt_vehicle_omega_{a}_radps"] = 0.1 * np.cos(k * t)
        cols[f"felt_platform_omega_{a}_radps"] = 0.07 * np.cos(k * t)
    for d in ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad"):
        cols[f"platform_{d}"] = 0.05 * np.sin(t)
        cols[f"setpoint_{d}"] = 0.05 * np.sin(t + 0.02)
    for c in LEG_COLUMNS:
        cols[c] = 1.2 + 0.05 * np.sin(t)
    cols["cueing_solve_ms"] = 1.0 + 0.5 * np.abs(np.sin(7 * t))
    cols["steering_wheel_angle_rad"] = 0.3 * np.sin(t)
    return cols


def _write(run_dir, cols, units=True):
    names = list(cols)
    data = np.column_stack([cols[n] for n in names])
    lines = [",".join(names)] + [",".join(repr(float(v)) for v in row) for row in data]
    (run_dir / "trace.csv").write_text("\n".join(lines) + "\n")
    if units:
        (run_dir / "trace.units.json").write_text(json.dumps({n: "1" for n in names}))


SUMMARY = {
    "status": "completed", "reason": "duration reached", "scenario": "double_lane_change",
    "metrics": {
        "channels": {"f_x": {"rms": 0.12, "nrms": 0.2, "correlation": 0.95, "delay_s": 0.03},
                     "omega_z": {"rms": 0.01, "nrms": 0.4, "correlation": 0.81, "delay_s": 0.05}},
        "limit_violations": {"legs": 0, "dof": 0},
        "false_cues": {"f_x": 3},
        "workspace_use": {"x": 0.41, "roll": 0.2},
        "solve_time_ms": {"p50": 1.1, "p99": 2.0, "max": 2.6},
    },
    "can": {"sent": 10000, "received": 9990, "rejected": 0, "bus_load": 0.31},
    "node_state": "parked",
}


def test_report_from_full_synthetic_trace(tmp_path):
    _write(tmp_path, _synthetic_trace())
    (tmp_path / "summary.json").write_text(json.dumps(SUMMARY))
    out = write_report(tmp_path)
    assert out == tmp_path / "report.html"
    text = out.read_text()
    pngs = {p.name for p in (tmp_path / "report").glob("*.png")}
    expected = {f"felt_f_{a}.png" for a in "xyz"} | {f"felt_omega_{a}.png" for a in "xyz"} | {
        "platform_dof.png", "leg_lengths.png", "solve_time.png", "driver.png"}
    assert expected <= pngs
    for p in (tmp_path / "report").glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # every image link is relative and points at an existing file
    links = re.findall(r"<img src='([^']+)'", text)
    assert links and all(not l.startswith("/") and (tmp_path / l).exists() for l in links)
    # the metrics table carries the summary's numbers
    for needle in ("completed", "duration reached", "0.95", "delay_s", "bus_load", "0.31", "p99", "parked"):
        assert needle in text
    assert "Missing trace columns" not in text


def test_report_from_truncated_trace_without_units_or_summary(tmp_path):
    cols = _synthetic_trace(n=3)
    keep = ["time_s", "felt_vehicle_f_x_mps2", "felt_platform_f_x_mps2", "leg1_len_m"]
    _write(tmp_path, {k: cols[k] for k in keep}, units=False)
    with open(tmp_path / "trace.csv", "a") as fh:   # a torn last line of an interrupted run
        fh.write("0.03,0.1")
    out = write_report(tmp_path)
    text = out.read_text()
    assert (tmp_path / "report" / "felt_f_x.png").exists()
    assert (tmp_path / "report" / "leg_lengths.png").exists()
    assert not (tmp_path / "report" / "felt_f_y.png").exists()
    assert "Missing trace columns" in text and "felt_vehicle_f_y_mps2" in text and "cueing_solve_ms" in text
    assert "summary.json missing" in text and "3 rows" in text


def test_report_with_header_only_trace(tmp_path):
    (tmp_path / "trace.csv").write_text("time_s,felt_vehicle_f_x_mps2\n")
    (tmp_path / "summary.json").write_text(json.dumps({"status": "failed", "reason": "FMU error at t=0"}))
    text = write_report(tmp_path).read_text()
    assert "failed" in text and "FMU error at t=0" in text and "0 rows" in text


def test_report_without_trace_names_the_file(tmp_path):
    with pytest.raises(ReportError, match="trace.csv"):
        write_report(tmp_path)


def test_report_puts_plots_first_and_tables_in_collapsible_sections(tmp_path):
    _write(tmp_path, _synthetic_trace())
    (tmp_path / "summary.json").write_text(json.dumps(SUMMARY))
    text = write_report(tmp_path).read_text()
    body = text[text.index("<body>"):]
    imgs = [m.start() for m in re.finditer(r"<img src='report/([^']+)'", body)]
    order = re.findall(r"<img src='report/([^']+)\.png'", body)
    # felt signals first, then the platform DOF and legs, then the solve times
    assert order[:6] == [f"felt_f_{a}" for a in "xyz"] + [f"felt_omega_{a}" for a in "xyz"]
    assert order.index("platform_dof") < order.index("leg_lengths") < order.index("solve_time") \
        < order.index("driver")
    tables = [m.start() for m in re.finditer(r"<table>", body)]
    assert tables and imgs and max(imgs) < min(tables)          # every plot above every table
    # every table sits inside a <details> section with a <summary> title, closed by default
    sections = re.findall(r"<details class='tables'( open)?><summary>([^<]+)</summary>\n<table>", body)
    assert len(sections) == len(tables)
    assert not any(opened for opened, _ in sections)
    titles = [t for _, t in sections]
    assert "Per-channel metrics (felt signals)" in titles and "CAN link" in titles
    assert body.count("<details") == body.count("</details>")


@pytest.mark.slow   # a bench run and a report
def test_a_run_without_its_report_gets_it_from_hil_report(tmp_path, capsys):
    """``[run] report = false`` leaves the report out of the run folder; ``hil report RUN_DIR``
    writes it from the trace and the summary afterwards."""
    from hil.bench.bench import run_bench
    from hil.cli.main import main
    from hil.config.bench import load_bench_config

    run_dir, summary = run_bench(load_bench_config(None, ["run.duration_s=0.5", 'cueing.algorithm="washout"',
                                                          "run.report=false"]), tmp_path / "run")
    assert summary["status"] == "completed"
    assert (run_dir / "trace.csv").is_file() and not (run_dir / "report.html").exists()
    assert main(["report", str(run_dir)]) == 0
    assert str(run_dir / "report.html") in capsys.readouterr().out
    page = (run_dir / "report.html").read_text()
    assert "Felt specific force x" in page and (run_dir / "report" / "felt_f_x.png").is_file()


@pytest.mark.parametrize("summary, says", [
    ({**SUMMARY, "limits": {"pos_min": [-0.2] * 6, "pos_max": [0.2] * 6, "len_min_m": 1.0, "len_max_m": 1.4}},
     "the run's summary.json (limits)"),
    ({**SUMMARY, "config": {"platform": {"geometry": "configs/platform/moog_6dof2000e.toml"}}},
     "moog_6dof2000e.toml (summary.json config.platform.geometry)"),
    ({**SUMMARY, "config": {"platform": {"geometry": "configs/platform/no_such_platform.toml"}}},
     "none drawn: the run's platform geometry cannot be read"),
    (SUMMARY, "none drawn: summary.json has neither limits nor config.platform.geometry"),
])
def test_the_report_says_where_its_limits_come_from_and_never_uses_another_platform(tmp_path, summary, says):
    """The limits on the plots are the run's own (summary limits, else its geometry file); a run
    that names none, or a file that is gone, gets no limits and the page says so: the default
    platform is never put in their place."""
    import html
    _write(tmp_path, _synthetic_trace())
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    text = write_report(tmp_path).read_text()
    assert "Limits on the plots: " in text and html.escape(says) in text


def test_report_plots_motion_sickness_of_car_and_platform(tmp_path):
    """With the head columns in the trace, the report plots MSI over time (car vs platform) right
    after the felt signals and lists the summary's ``sickness`` entry; without them, no plot."""
    from hil import trace_schema
    from hil.constants import G_MPS2

    cols = _synthetic_trace(n=3000)
    t = cols["time_s"]
    for name in trace_schema.VEHICLE_HEAD + trace_schema.PLATFORM_HEAD:
        cols[name] = np.zeros_like(t)
    cols["vehicle_f_z_mps2"] = -G_MPS2 - 3.0 * np.sin(2 * np.pi * 0.2 * t)
    cols["platform_f_z_mps2"] = -G_MPS2 - 1.0 * np.sin(2 * np.pi * 0.2 * t)
    _write(tmp_path, cols)
    sickness = {"model": "svc_6dof", "car": {"msi_end_pct": 0.123}, "platform": {"msi_end_pct": 0.0456},
                "added": {"msi_end_pct": -0.0774}}
    (tmp_path / "summary.json").write_text(json.dumps({**SUMMARY, "sickness": sickness}))
    text = write_report(tmp_path).read_text()
    order = re.findall(r"<img src='report/([^']+)\.png'", text)
    assert order.index("sickness") == 6 and (tmp_path / "report" / "sickness.png").read_bytes()[:4] == b"\x89PNG"
    assert "Motion sickness (SVC model" in text and "0.0456" in text and "-0.0774" in text

    other = tmp_path / "no_head"
    other.mkdir()
    _write(other, _synthetic_trace())
    write_report(other)
    assert not (other / "report" / "sickness.png").exists()


UDP = {"format": "hil", "address": "127.0.0.1", "port": 4444, "recording": "udp_recording.csv",
       "receiver": {"datagrams": 1210, "decoded": 1203, "truncated": 2, "oversized": 0, "bad_magic": 1,
                    "bad_version": 0, "bad_crc": 3, "malformed": 0, "foreign_sender": 1, "read_capped_ticks": 0,
                    "discarded_before_start": 0, "kernel_drops": 0},
       "stream": {"accepted": 1180, "lost": 57, "duplicate": 4, "reordered": 11, "stale_stamp": 0,
                  "implausible_nonfinite": 5, "implausible_range": 2, "implausible_spike": 1, "paused_packets": 40,
                  "pauses": 1, "stops": 1, "resumes": 1, "held_periods": 30, "decay_periods": 120, "parks": 0,
                  "resyncs": 0, "new_counter": 7}}


def test_a_live_runs_report_has_the_udp_counters_and_no_other_run_has_the_section(tmp_path):
    live, plain = tmp_path / "live", tmp_path / "plain"
    for d, summary in ((live, {**SUMMARY, "udp": UDP}), (plain, SUMMARY)):
        d.mkdir()
        _write(d, _synthetic_trace(n=50))
        (d / "summary.json").write_text(json.dumps(summary))
    text = write_report(live).read_text()
    body = text[text.index("<summary>Live UDP source"):]
    body = body[:body.index("</details>")]
    rows = dict(re.findall(r"<tr><td>([^<]+)</td><td>(.*?)</td></tr>", body))
    assert rows["source"] == "format hil, 127.0.0.1:4444, recording udp_recording.csv"
    assert rows["received"] == "datagrams 1210, decoded 1203, accepted 1180"
    assert rows["dropped: CRC"] == "bad_crc <b>3</b>"
    assert rows["dropped: foreign sender"] == "foreign_sender <b>1</b>"
    assert rows["dropped: order"] == "duplicate <b>4</b>, reordered <b>11</b>, stale_stamp 0"
    assert rows["dropped: implausible"] == \
        "implausible_nonfinite <b>5</b>, implausible_range <b>2</b>, implausible_spike <b>1</b>"
    assert rows["gaps"].startswith("lost <b>57</b>, held_periods 30, decay_periods 120")
    assert rows["pauses"] == "pauses 1, paused_packets 40" and rows["stops and parks"] == "stops 1, resumes 1, parks 0"
    assert rows["kernel and reads"] == "kernel_drops 0, read_capped_ticks 0"
    assert rows["other"] == "stream.new_counter 7"               # a counter the report does not know yet
    # every counter of the summary is in the section, once
    items = [re.sub(r"</?b>", "", x).split(" ")[0].removeprefix("stream.")
             for g, cells in rows.items() if g != "source" for x in cells.split(", ")]
    assert sorted(items) == sorted([*UDP["receiver"], *UDP["stream"]])
    assert "udp.receiver" not in text                             # not repeated under "Other summary values"
    plain_text = write_report(plain).read_text()
    assert "Live UDP source" not in plain_text and "datagrams" not in plain_text
