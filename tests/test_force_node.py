"""Leg forces on the link and in the node (issue #29, part 3): the LegForce frames, the node's
over-force and I²t faults, its park inside the actuators' forces, and a platform without forces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.bench.blocks import LegForceMonitor
from hil.bench.faults import FaultsParams
from hil.can import DBC_PATH, LinkCodec
from hil.can.frame import data_frame
from hil.config import from_dict
from hil.errors import ConfigError
from hil.node import NodeParams, PlatformNode
from hil.node.node import ForceSupervisor
from hil.platform.kinematics import load_platform

HEAVY = "configs/platform/payload_heavy_offcentre.toml"
DT = 1e-3


@pytest.fixture(scope="module")
def rigid():
    return load_platform(model="rigid_body")


@pytest.fixture(scope="module")
def heavy():
    from hil import REPO_ROOT
    return load_platform(model="rigid_body", payload=REPO_ROOT / HEAVY)


def _node(platform, **keys) -> PlatformNode:
    return PlatformNode(platform, from_dict(NodeParams, keys, key="node"))


# ---- the frames -----------------------------------------------------------------------------------

def test_leg_force_frames_round_trip_through_cantools_with_e2e(rigid):
    codec = LinkCodec(rigid.neutral_leg_len_m)
    forces = [23750.4, -1.2, 0.0, 7916.8, -23750.4, 12345.6]
    frames = codec.encode_forces(forces, 13)
    assert [f.arbitration_id for f in frames] == [0x212, 0x213] == list(codec.force_ids)
    got = []
    for f in frames:
        half, values, counter, ok = codec.unpack_forces(f)
        assert ok and counter == 13 and len(f.data) == 8
        got += values
        dec = codec.decode(f)                                 # the DBC itself, through cantools
        assert dec.ok and dec.counter == 13
        assert [dec.values[f"Leg{3 * half + j + 1}Force"] for j in range(3)] == list(values)
    np.testing.assert_allclose(got, forces, atol=0.5)         # 1 N per bit
    # the range covers the peak force with margin; beyond it the range end is sent
    assert codec.force_range_N >= 1.3 * rigid.actuator.force_peak_N
    _, values, _, _ = codec.unpack_forces(codec.encode_forces([1e6, -1e6, 0, 0, 0, 0], 0)[0])
    assert values[:2] == (32767.0, -32768.0)
    # every single-bit error of a frame fails its E2E check
    for bit in range(64):
        data = bytearray(frames[0].data)
        data[bit >> 3] ^= 1 << (bit & 7)
        frame = data_frame(frames[0].arbitration_id, data)
        assert not codec.unpack_forces(frame)[3]
    with pytest.raises(Exception, match="finite"):
        codec.encode_forces([math.nan] + [0.0] * 5, 0)


def test_the_existing_frames_keep_their_layout_and_new_fault_bits_are_free_bits():
    import cantools

    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    layout = {m.name: [(s.name, s.start, s.length) for s in m.signals] for m in db.messages}
    assert layout["PlatformStatus"][:9] == [("CRC", 0, 8), ("Counter", 8, 4), ("State", 12, 4), ("Fault_Crc", 16, 1),
                                            ("Fault_Counter", 17, 1), ("Fault_Watchdog", 18, 1),
                                            ("Fault_Limit", 19, 1), ("Fault_Estop", 20, 1), ("Warn_Clamped", 21, 1)]
    assert ("Fault_Overforce", 22, 1) in layout["PlatformStatus"] and ("Fault_I2t", 23, 1) in layout["PlatformStatus"]
    assert layout["PlatformStatus"][-4:] == [("RejectedCrc", 24, 8), ("RejectedCounter", 32, 8),
                                             ("RejectedOther", 40, 8), ("ClampedSetpoints", 48, 8)]
    for name in ("LegFeedback123", "LegSetpoint456"):
        assert [x[1:] for x in layout[name]] == [(0, 8), (8, 4), (16, 16), (32, 16), (48, 16)]
    codec = LinkCodec()
    # a status without the new faults has the bytes it always had (bits 22, 23 zero) ...
    old = bytes(codec.encode_status("fault", {"estop"}, 1, 2, 3, 4, False, 5).data)
    assert old[2] == 0x10 and old[3:7] == bytes([1, 2, 3, 4])
    # ... and the new faults decode by name
    for fault, bit in (("overforce", 0x40), ("i2t", 0x80)):
        frame = codec.encode_status("fault", {fault}, 0, 0, 0, 0, False, 0)
        assert frame.data[2] == bit
        assert codec.decode(frame).values[f"Fault_{fault.capitalize()}"] == 1


def test_the_node_sends_force_frames_only_when_its_platform_reports_forces(rigid):
    node = _node(rigid)
    codec = node.codec
    node.step(0)
    assert {f.arbitration_id for f in node.outbox()} == {codec.status_id, *codec.feedback_ids}
    forces = [1000.0, 2000.0, -3000.0, 4000.0, 5000.0, 6000.0]
    for k in range(1, 21):
        node.step(k, legs_force_N=forces)
        frames = node.outbox()
        if k % node.status_ticks == 0:
            assert [f.arbitration_id for f in frames][-2:] == list(codec.force_ids)
            heard = LegForceMonitor(codec)
            heard.take(frames, k * DT)
            assert heard.pairs == 1 and heard.last_N == forces
    st = node.status().to_dict()
    assert st["forces"]["samples"] == 20 and st["forces"]["peak_force_N"]["leg6"] == 6000.0
    assert "absent" in _node(rigid).status().to_dict()["forces"]


def test_the_bench_monitor_counts_bad_frames_and_pairs_only_equal_counters():
    codec = LinkCodec()
    heard = LegForceMonitor(codec)
    a = codec.encode_forces([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 1)
    b = codec.encode_forces([-7.0] * 6, 2)
    bad = data_frame(a[0].arbitration_id, bytearray([a[0].data[0] ^ 1]) + a[0].data[1:])
    heard.take([bad, a[1], b[0], a[1]], 0.5)             # a[0] corrupted; b[0] and a[1] differ in counter
    assert heard.pairs == 0 and heard.rejected == 1 and "absent" in heard.summary()
    heard.take([b[1]], 0.6)
    assert heard.pairs == 1 and heard.summary()["peak_force_N"]["leg1"] == 7.0 and heard.last_t_s == 0.6


# ---- over-force -----------------------------------------------------------------------------------

def test_over_force_latches_after_the_configured_time_and_not_before(rigid):
    limit = rigid.actuator.force_peak_N
    node = _node(rigid, over_force_s=0.03)
    n = 30
    over = [0.0, limit * 1.01, 0.0, 0.0, 0.0, 0.0]
    ok = [0.0, limit * 0.99, 0.0, 0.0, 0.0, 0.0]
    k = 0
    for _ in range(3):                           # bursts of exactly over_force_s, then a tick below
        for _ in range(n):
            node.step(k, legs_force_N=over)
            k += 1
        node.step(k, legs_force_N=ok)
        k += 1
    assert node.state == "parked" and not node.active_faults
    k0 = k
    for _ in range(n):
        node.step(k, legs_force_N=over)
        k += 1
    assert not node.active_faults                # n ticks above: exactly over_force_s
    node.step(k, legs_force_N=over)              # one more: longer than over_force_s
    assert node.state == "fault" and node.active_faults == {"overforce"}
    assert node.fault_log == [("overforce", (k0 + n) * DT)]
    st = node.status().to_dict()["forces"]
    assert st["overforce_faults"] == 1 and st["i2t_faults"] == 0 and st["force_limit_N"] == limit
    # the fault reaches the bench in PlatformStatus
    node.emit_status()
    dec = [node.codec.decode(f) for f in node.outbox() if f.arbitration_id == node.codec.status_id]
    assert dec[-1].values["Fault_Overforce"] == 1 and dec[-1].values["State"] == "fault"


def test_a_configured_force_limit_replaces_the_actuators_peak(rigid):
    node = _node(rigid, force_limit_N=5000.0, over_force_s=0.0)
    node.step(0, legs_force_N=[0.0, 0.0, 0.0, 0.0, 0.0, -4999.0])
    assert not node.active_faults
    node.step(1, legs_force_N=[0.0, 0.0, 0.0, 0.0, 0.0, -5001.0])   # magnitude: tension counts too
    assert node.active_faults == {"overforce"}


# ---- I²t --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("ratio, tau, level", [(1.5, 2.0, 1.0), (2.0, 1.0, 0.5), (1.2, 0.7, 1.3)])
def test_i2t_latches_at_the_analytic_crossing_time_of_a_constant_overload(rigid, ratio, tau, level):
    cont = rigid.actuator.force_cont_N
    node = _node(rigid, thermal_time_constant_s=tau, i2t_limit=level)
    t_cross = -tau * math.log(1.0 - level / ratio ** 2)
    n = math.ceil(t_cross / DT)                 # the sample on which theta reaches the level
    assert abs(t_cross / DT - round(t_cross / DT)) > 1e-3      # not on a tick boundary (no tie)
    forces = [0.0, 0.0, 0.0, -ratio * cont, 0.0, 0.0]
    k = 0
    while not node.active_faults and k < 10 * n:
        node.step(k, legs_force_N=forces)
        k += 1
    assert node.active_faults == {"i2t"}
    assert node.fault_log == [("i2t", (n - 1) * DT)]          # the first sample is tick 0
    assert node.status().to_dict()["forces"]["i2t_faults"] == 1


def test_i2t_of_the_platform_files_time_constant_and_no_fault_at_the_continuous_force(rigid):
    a = rigid.actuator
    sup = ForceSupervisor(DT, a.force_peak_N, 50, a.force_cont_N, a.thermal_time_constant_s, 1.0)
    f = [2.0 * a.force_cont_N] * 6
    t_cross = -300.0 * math.log(1.0 - 1.0 / 4.0)               # 86.3 s
    n = math.ceil(t_cross / DT)
    for k in range(n - 1):
        assert sup.update(k, f) == (False, False)
    assert sup.update(n - 1, f) == (False, True)
    sup = ForceSupervisor(DT, a.force_peak_N, 50, a.force_cont_N, a.thermal_time_constant_s, 1.0)
    for k in range(0, 3_000_000, 1000):                         # 3000 s = 10 tau, sampled each second
        assert not sup.update(k, [a.force_cont_N] * 6)[1]
    assert sup.peak_thermal == pytest.approx(1.0, abs=1e-4) and sup.peak_thermal < 1.0


# ---- keys and the park's bound ----------------------------------------------------------------------

@pytest.mark.parametrize("keys, key, words", [
    ({"force_limit_N": -1.0}, "node.force_limit_N", "> 0.0"),
    ({"over_force_s": 0.0005}, "node.over_force_s", "whole number"),
    ({"over_force_s": 60.0}, "node.over_force_s", "<= 5.0"),
    ({"i2t_limit": 0.0}, "node.i2t_limit", "> 0.0"),
    ({"thermal_time_constant_s": 0.0}, "node.thermal_time_constant_s", "> 0.0"),
    ({"park_force_fraction": 1.5}, "node.park_force_fraction", "<= 1.0"),
    ({"force_cont_N": 2e7}, "node.force_cont_N", "<= 10000000.0"),
    ({"park_force_fraction": 0.2}, "node.park_force_fraction", "weight alone"),
])
def test_bad_force_keys_are_one_line_errors_naming_the_key(heavy, keys, key, words):
    with pytest.raises(ConfigError) as exc:
        _node(heavy, **keys)
    assert exc.value.key == key and words in str(exc.value) and "\n" not in str(exc.value)


def test_bad_force_injection_keys_name_the_key():
    with pytest.raises(ConfigError, match=r"faults\.platform\.force_offset_legs\[0\].*1\.\.6"):
        FaultsParams.from_table({"platform": {"force_offset_legs": [7]}})
    with pytest.raises(ConfigError, match=r"faults\.platform\.force_offset_N.*nonzero"):
        FaultsParams.from_table({"platform": {"force_offset_bursts": [{"start_s": 1.0, "duration_s": 0.1}]}})
    assert FaultsParams.from_table({"platform": {"force_offset_N": 1e4, "force_offset_bursts": [
        {"start_s": 1.0, "duration_s": 0.1}]}}).enabled


def test_the_park_accelerations_are_bounded_by_the_actuators_at_the_payload(rigid, heavy):
    from hil.platform.dynamics import envelope_poses, park_acc_bound

    light, loaded = _node(rigid), _node(heavy)
    # the default payload: the ramps as configured (the bound is far above them) ...
    assert light.park_acc_bound_mps2 > 3.0 and light.brake_acc_mps2 == 3.0 and light.ramp_acc_mps2 == 0.5
    # ... the heavy off-centre one brakes more gently than brake_acc_mps2
    bound = loaded.park_acc_bound_mps2
    assert 2.0 < bound < 3.0 and loaded.brake_acc_mps2 == bound and loaded.ramp_acc_mps2 == 0.5
    # the bound over the envelope the node can park from, at the configured fraction of the peak force
    a = heavy.actuator
    assert park_acc_bound(heavy, heavy.payload, a, 0.8 * a.force_peak_N, envelope_poses(heavy, 0.995)) == \
        pytest.approx(bound, rel=1e-6)
    # a heavier body or a lower limit can only lower it
    assert park_acc_bound(heavy, heavy.payload, a, 0.5 * a.force_peak_N) < bound


# ---- the bench ----------------------------------------------------------------------------------------

def _bench(tmp_path, name, sets):
    from hil.bench.bench import run_bench
    from hil.config.bench import load_bench_config

    cfg = load_bench_config(None, ['cueing.algorithm="washout"', "run.report=false", *sets])
    return run_bench(cfg, tmp_path / name)


def _trace(run_dir):
    header = (run_dir / "trace.csv").read_text().split("\n", 1)[0].split(",")
    return header, np.loadtxt(run_dir / "trace.csv", delimiter=",", skiprows=1)


@pytest.mark.slow
def test_heavy_payload_over_force_fault_parks_inside_the_force_limits(tmp_path, heavy):
    """A reported over-force on leg 2 of the heavy off-centre payload, braking hard (the platform
    pitched, legs 3 and 6 13 cm out), with a low park pose (legs 12 cm in): a burst of 40 ms
    (shorter than over_force_s) does nothing; one of 300 ms latches overforce 50 ms + one tick
    after it starts. The park comes down 25 cm under power: its recorded leg forces stay below
    the park's force fraction of the limit, the legs move at the ramp's speed and below the
    park's acceleration bound (no drop), and they come to rest at the park pose."""
    from hil import trace_schema as ts

    run_dir, s = _bench(tmp_path, "heavy", [
        'run.scenario="accel_brake"', "run.duration_s=6.5", 'platform.model="rigid_body"', f'platform.payload="{HEAVY}"',
        "node.park_offset_m=-0.12",
        "faults.platform.force_offset_N=30000.0", "faults.platform.force_offset_legs=[2]",
        "faults.platform.force_offset_bursts=[{start_s=2.0, duration_s=0.04}, {start_s=3.0, duration_s=0.3}]"])
    assert s["status"] == "completed", s["reason"]
    node = s["platform_node"]
    assert node["faults"] == [{"name": "overforce", "t_s": pytest.approx(3.0 + 0.05 + 0.001)}]
    assert node["forces"]["overforce_faults"] == 1 and node["final_state"] == "fault"
    assert s["faults"]["injected"]["platform_force"] == 340
    heard = s["link"]["leg_force"]
    assert heard["pairs"] >= 640 and heard["peak_force_N"]["leg2"] == 32767.0    # the offset, at the range end
    header, x = _trace(run_dir)
    t = x[:, 0]
    col = {n: x[:, header.index(n)] for n in header}
    forces = np.column_stack([col[n] for n in ts.LEG_FORCE])
    legs = np.column_stack([col[f"leg{i}_len_m"] for i in range(1, 7)])
    cmd = np.column_stack([col[f"leg{i}_len_cmd_m"] for i in range(1, 7)])
    vel = np.column_stack([col[f"leg{i}_vel_mps"] for i in range(1, 7)])
    acc = np.column_stack([col[f"leg{i}_acc_mps2"] for i in range(1, 7)])
    fault = t >= 3.051
    assert np.max(legs[t <= 3.05][-1] - legs[-1]) > 0.2              # the park came down
    park = t > 3.305                                    # after the burst: the park's own forces
    assert np.max(np.abs(forces[park])) < 0.8 * heavy.actuator.force_peak_N
    assert np.max(np.abs(vel[fault])) < 0.1 * 1.1       # the ramp's speed (servo overshoot 4 %)
    assert np.max(np.abs(acc[fault])) < node["forces"]["park_acc_bound_mps2"]
    park_m = np.asarray(heavy.neutral_leg_len_m) - 0.12
    np.testing.assert_allclose(cmd[-1], park_m, atol=1e-6)            # the park pose ...
    np.testing.assert_allclose(legs[-1], park_m, atol=1e-3)           # ... the legs there
    assert np.max(np.abs(vel[-10:])) < 1e-3 and col["node_state"][-1] == 5     # at rest, fault latched


@pytest.mark.slow
def test_a_kinematic_platform_sends_no_forces_and_the_run_says_they_are_absent(tmp_path):
    import can

    run_dir, s = _bench(tmp_path, "kin", ["run.duration_s=1.0", 'platform.model="kinematic"', 'link.log_format="asc"'])
    assert s["status"] == "completed", s["reason"]
    assert "absent" in s["link"]["leg_force"] and "absent" in s["platform_node"]["forces"]
    assert "kinematic" in s["metrics"]["actuators"]["absent"]
    ids = {m.arbitration_id for m in can.LogReader(str(run_dir / "can.asc"))}
    assert {0x200, 0x210, 0x211} <= ids and not ids & {0x212, 0x213}


@pytest.mark.slow
def test_a_rigid_body_run_sends_forces_the_bench_hears(tmp_path):
    run_dir, s = _bench(tmp_path, "rigid", ["run.duration_s=1.0", 'platform.model="rigid_body"'])
    assert s["status"] == "completed", s["reason"]
    heard, node = s["link"]["leg_force"], s["platform_node"]["forces"]
    assert heard["pairs"] == 100 and heard["frames_rejected"] == 0
    for leg in heard["peak_force_N"]:                   # the node's floats, to the frames' 1 N
        assert heard["peak_force_N"][leg] <= node["peak_force_N"][leg] + 0.5
        assert heard["peak_force_N"][leg] > 100.0       # the payload hangs on the legs
    assert s["platform_node"]["active_faults"] == [] and node["peak_i2t"] < 0.1


@pytest.mark.slow
def test_a_remote_rigid_body_node_sends_its_forces_and_faults_to_the_bench(tmp_path):
    """``hil platform-node``'s loop (lock-stepped, in a thread) on a rigid-body platform with the
    heavy payload and a short I²t time constant and a low level (leg 3 holds 4.2 kN of 7.9 kN
    continuous: (F/F_c)² = 0.28 crosses 0.2 after ~0.13 s): the bench, across the bus, hears the
    LegForce pairs and the node's latched i2t fault in PlatformStatus."""
    import threading

    from hil.bench.bench import run_bench
    from hil.cli.node import NodeProcess
    from hil.config.bench import load_bench_config

    channel = f"hil-force-remote-{id(tmp_path):x}"
    common = ['cueing.algorithm="washout"', "run.report=false", f'link.channel="{channel}"', 'link.interface="virtual"',
              "node.thermal_time_constant_s=0.1", "node.i2t_limit=0.2"]
    node_cfg = load_bench_config(None, common + ['platform.model="rigid_body"', f'platform.payload="{HEAVY}"'])
    proc = NodeProcess(node_cfg, "virtual", channel)
    stop = {"flag": False}
    server = threading.Thread(target=proc.serve, args=(30.0, stop), daemon=True)
    server.start()
    try:
        run_dir, s = run_bench(load_bench_config(None, common + ['platform.fmu="remote"', "run.duration_s=0.5"]),
                               tmp_path / "remote")
    finally:
        stop["flag"] = True
        server.join(10.0)
        proc.close()
    heard = s["link"]["leg_force"]
    assert heard["pairs"] >= 400 and heard["frames_rejected"] == 0
    assert max(heard["peak_force_N"].values()) > 4000.0          # the heavy payload's static forces
    assert s["platform_node"]["faults"] == [{"name": "i2t", "t_s": None}]      # from the Fault_I2t bit
    # the trace records the heard forces (sample-and-hold, NaN before the first pair), the
    # summary their metrics; the drives' columns and metrics are absent across the bus
    from hil import trace_schema as ts

    header, x = _trace(run_dir)
    assert ts.has_leg_forces(header) and not set(ts.DRIVES) & set(header)
    forces = x[:, [header.index(n) for n in ts.LEG_FORCE]]
    heard_rows = np.all(np.isfinite(forces), axis=1)
    first = int(np.argmax(heard_rows))
    assert heard_rows[first:].all() and first <= 2          # from the first status period on
    assert np.all(np.abs(forces[heard_rows]) <= max(heard["peak_force_N"].values()))
    assert np.all(forces[heard_rows] == np.round(forces[heard_rows]))      # the frames' 1 N steps
    act = s["metrics"]["actuators"]
    assert act["source"] == "LegForce frames" and act["energy_J"] is None and "remote" in act["drives_absent"]
    assert act["peak_force_N"]["overall"] == pytest.approx(np.max(np.abs(forces[heard_rows])))
    assert act["peak_force_N"]["overall"] > 4000.0
    (name, t_s), = proc.node.fault_log
    assert name == "i2t" and 0.08 < t_s < 0.25


def test_the_platform_fmu_at_the_park_bound_needs_less_than_the_parks_force_fraction(platform_fmu, heavy):
    """An independent check of :func:`park_acc_bound` against the rigid-body FMU (its own C
    dynamics and drives): the heavy off-centre payload, brought gently to the pitch extreme of the
    envelope with the largest static leg force (roll), then every leg driven with accelerations of the
    bound's magnitude (0.15 s each way, twice, towards neutral and back): the reported leg forces stay below the park's force
    fraction of the peak force."""
    from hil.fmi.mapping import open_role_slave
    from hil.node.node import NodeParams
    from hil.platform.dynamics import park_acc_bound
    from hil.platform.kinematics import inverse_kinematics
    from hil.signals import LEG_FORCE, LEG_SETPOINT

    fraction = NodeParams().park_force_fraction
    a = heavy.actuator
    bound = park_acc_bound(heavy, heavy.payload, a, fraction * a.force_peak_N)
    pose = np.zeros(6)
    pose[3] = 0.99 * heavy.pos_max[3]                       # roll right: 6.6 kN static on a leg
    start, far = np.asarray(heavy.neutral_leg_len_m), inverse_kinematics(heavy, pose)
    t_move = 0.15
    bang = [bound] * round(t_move / DT) + [-bound] * round(t_move / DT)
    acc = np.array(bang + [-x for x in bang])               # out by a t_move^2 and back, at rest
    vel = np.cumsum(acc) * DT
    offset = np.cumsum(vel) * DT
    n_blend, n_hold = 2000, 500
    blend = 0.5 - 0.5 * np.cos(np.pi * np.arange(1, n_blend + 1) / n_blend)
    legs = np.vstack([start + blend[:, None] * (far - start), np.tile(far, (n_hold, 1)),
                      far - np.sign(far - start)[None, :] * offset[:, None]])     # towards neutral and back
    slave = open_role_slave(platform_fmu, "platform", platform_cfg=heavy, default_parameters=heavy.fmu_parameters())
    try:
        setp, force = slave.inputs(list(LEG_SETPOINT)), slave.outputs(list(LEG_FORCE))
        forces = []
        for k, row in enumerate(legs):
            setp.set([float(x) for x in row])
            slave.do_step(k * DT, DT)
            forces.append(force.get())
    finally:
        slave.close()
    forces = np.abs(np.array(forces))
    moving = forces[n_blend + n_hold:]
    assert np.max(forces[n_blend:n_blend + n_hold]) > 6000.0        # the rolled heavy payload's statics
    assert np.all(legs <= heavy.len_max_m) and np.all(legs >= heavy.len_min_m)
    assert np.max(moving) > np.max(forces[n_blend:n_blend + n_hold]) + 500.0   # the motion needs force
    assert np.max(moving) < fraction * a.force_peak_N
