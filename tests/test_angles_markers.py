"""Issue 21, item 3 (motion capture in): ``.trc`` markers -> the model's joint angles -> a trial file.

Markers are generated from the model's own forward kinematics (the whole hand: three markers on each
phalanx and metacarpal, four on the palm), carried by a palm that turns and moves in the lab: without noise
``handdyn.model.kinematics.angles_from_markers`` recovers every angle exactly; a short occlusion is bridged
and counted, a long one leaves the chain's joints empty and counted (never invented); the hand length is
recovered by the scale fit; ``handdyn angles`` writes a trial the other commands read.  The ``.trc`` reader
names the file, row and marker of bad data.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from handdyn.core.markers import MarkerData, MarkerMap, read_marker_map, read_trc, write_trc
from handdyn.errors import InputError
from handdyn.model import load_hand_model

HL = 0.185


def _marker_set(hand):
    from handdyn.model.kinematics import cluster_marker_map

    return cluster_marker_map(hand, HL)


def _generate(hand, mmap, n=60, noise_m=0.0, seed=0, still=False):
    from handdyn.model.kinematics import markers_from_angles

    rng = np.random.default_rng(seed)
    t = np.arange(n) / 120.0
    C, J = hand.layout.shape
    true = np.full((n, C, J), np.nan)
    for i, c in enumerate(hand.chains):
        for k, j in enumerate(c.joints):
            amp = rng.uniform(0.2, 1.2) * (0.25 if j.name.endswith("_aa") else 1.0)
            true[:, i, k] = 0.0 if still else rng.uniform(-0.2, 0.2) + amp * (1 - np.cos(np.pi * t / t[-1])) / 2
    tl = 0.0 * t if still else t                # a static trial: the hand does not move in the lab either
    a = 0.4 * tl
    R = np.stack([np.stack([np.cos(a), -np.sin(a), 0 * a], -1), np.stack([np.sin(a), np.cos(a), 0 * a], -1),
                  np.stack([0 * a, 0 * a, 1 + 0 * a], -1)], 1)
    p = np.stack([0.3 + 0 * a, 0.1 * tl, 0.9 + 0 * a], -1)
    xyz = markers_from_angles(hand, mmap, true, t, HL, palm_rotation=R, palm_position=p).xyz
    xyz += rng.normal(0.0, noise_m, xyz.shape)
    return MarkerData(t, mmap.names, xyz, 120.0), true


@pytest.fixture(scope="module")
def setup():
    hand = load_hand_model("whole-hand")
    mmap = _marker_set(hand)
    data, true = _generate(hand, mmap)
    return hand, mmap, data, true


def test_noise_free_markers_give_the_angles_back(setup):
    from handdyn.model.kinematics import angles_from_markers

    hand, mmap, data, true = setup
    res = angles_from_markers(hand, data, mmap, HL, iterations=12)
    assert res.solved.all()
    err = np.degrees(np.abs(res.angles - true))[:, hand.layout.exists]
    assert np.nanmax(err) < 0.01
    assert res.palm_rms_mm < 1e-6 and max(res.residual_mm.values()) < 0.01


def test_noisy_markers_are_pooled_over_the_movement():
    """1 mm of noise per coordinate, 120 frames: the per-frame solutions carry it at full bandwidth (5 deg at
    the DIP); the movement smoother (default) pools the frames: the worst joint's RMSE falls to less than
    0.45x, every CMC and MCP angle is within 1 deg, the markers' noise is estimated from the fit (1 mm), and
    the reported posterior std is of the size of the actual error (docs/model-exchange.md has the table)."""
    from handdyn.model.kinematics import angles_from_markers

    hand = load_hand_model("whole-hand")
    mmap = _marker_set(hand)
    data, true = _generate(hand, mmap, n=120, noise_m=1e-3, seed=5)
    ex = hand.layout.exists
    per = angles_from_markers(hand, data, mmap, HL, iterations=12, smooth=False)
    sm = angles_from_markers(hand, data, mmap, HL, iterations=12)
    assert per.smoothing == {} and set(sm.smoothing) == {"palm", *hand.chain_names}
    r_per = np.sqrt(np.mean(np.degrees(per.angles - true) ** 2, axis=0))
    r_sm = np.sqrt(np.mean(np.degrees(sm.angles - true) ** 2, axis=0))
    assert r_per[ex].max() > 4.0
    assert r_sm[ex].max() < 0.45 * r_per[ex].max(), (r_sm[ex].max(), r_per[ex].max())
    names = np.array([[j.name for j in c.joints] + [""] * (hand.layout.shape[1] - c.n_joints) for c in hand.chains])
    proximal = np.isin(names, ("cmc_fe", "cmc_aa", "mcp_aa", "mcp")) & ex
    assert r_sm[proximal].max() < 1.0, r_sm[proximal].max()
    for c in (*hand.chain_names, "palm"):
        assert sm.smoothing[c]["marker_noise_mm"] == pytest.approx(1.0, rel=0.1)
    dip = [(i, c.joints.index(j)) for i, c in enumerate(hand.chains) for j in c.joints if j.name in ("dip", "ip")]
    for i, k in dip:
        st = sm.smoothing[hand.chain_names[i]]["smoothed_std_deg"][hand.chains[i].joints[k].name]
        assert 0.4 < r_sm[i, k] / st < 2.5


def test_gaps_are_bridged_or_left_empty_never_invented(setup):
    from handdyn.model.kinematics import angles_from_markers

    hand, mmap, data, true = setup
    xyz = data.xyz.copy()
    k_short = mmap.names.index("index_distal_50")
    k_long = mmap.names.index("ring_middle_90")
    xyz[20:25, k_short] = np.nan                  # 42 ms: bridged
    xyz[30:50, k_long] = np.nan                   # 167 ms: the ring finger is left empty there
    res = angles_from_markers(hand, MarkerData(data.time, data.names, xyz, 120.0), mmap, HL, iterations=12)
    assert res.bridged["index_distal_50"] == 1 and res.bridged["ring_middle_90"] == 0   # one gap (x, y, z)
    ring = hand.chain_names.index("ring")
    assert res.unsolved_frames["ring"] == 20 and np.isnan(res.angles[30:50, ring]).all()
    assert res.solved[:30, ring].all() and res.solved[50:, ring].all()
    assert res.unsolved_frames["index"] == 0
    index = hand.chain_names.index("index")
    # a linearly bridged marker: the DIP errs by up to about 1 deg over the 42 ms gap of a fast flexion
    assert np.degrees(np.abs(res.angles[20:25, index] - true[20:25, index])).max() < 1.5


def test_the_scale_fit_finds_the_hand_length(setup):
    from handdyn.model.kinematics import angles_from_markers

    hand, mmap, data, _ = setup
    res = angles_from_markers(hand, data, mmap, HL * 1.08, fit_scale=True)
    assert res.hand_length_m == pytest.approx(HL, rel=2e-3)


def test_trc_round_trip_and_bad_files(tmp_path, setup):
    _, _, data, _ = setup
    xyz = data.xyz.copy()
    xyz[3, 1] = np.nan
    p = write_trc(tmp_path / "m.trc", MarkerData(data.time, data.names, xyz, 120.0))
    back = read_trc(p)
    assert back.names == data.names and back.rate_hz == 120.0
    np.testing.assert_allclose(back.xyz, xyz, atol=1e-12)
    assert np.isnan(back.xyz[3, 1]).all()
    lines = p.read_text().splitlines()
    bad = tmp_path / "bad.trc"
    bad.write_text("\n".join(lines[:7] + [lines[7].replace(lines[7].split("\t")[4], "x", 1)] + lines[8:]))
    with pytest.raises(InputError, match=r"row 8, marker .*: 'x' is not a number") as e:
        read_trc(bad)
    assert "bad.trc" in str(e.value)
    swapped = lines[:6] + [lines[7], lines[6]] + lines[8:]           # frames 1 and 2 exchanged
    (tmp_path / "order.trc").write_text("\n".join(swapped))
    with pytest.raises(InputError, match=r"row 8: time 0\.0 s does not increase"):
        read_trc(tmp_path / "order.trc")
    (tmp_path / "no.trc").write_text("time,x\n0,1\n")
    with pytest.raises(InputError, match="not a .trc file"):
        read_trc(tmp_path / "no.trc")


def test_marker_map_names_what_is_wrong(tmp_path):
    hand = load_hand_model("whole-hand")
    p = tmp_path / "map.toml"
    p.write_text('[markers]\nA = {segment = "index.proximal", position = [10, 0, 8]}\n'
                 'B = {segment = "index.knuckle", position = [10, 0, 8]}\n')
    with pytest.raises(InputError, match=r"markers\.B\.segment: 'index\.knuckle' is not"):
        read_marker_map(p, hand)
    p.write_text('[markers]\nA = {segment = "palm", position = [10, 0]}\n')
    with pytest.raises(InputError, match=r"markers\.A\.position: three finite numbers"):
        read_marker_map(p, hand)
    p.write_text('[marker_map]\nunits = "mm"\n[markers]\nA = {segment = "palm", position = [10, 0, 5]}\n')
    assert read_marker_map(p, hand).position[0].tolist() == pytest.approx([0.01, 0.0, 0.005])


def test_angles_command_writes_a_trial_the_other_commands_read(setup, tmp_path, cli):
    hand, mmap, data, true = setup
    trc = write_trc(tmp_path / "grasp.trc", data)
    lines = ["[marker_map]", 'units = "m"', "[markers]"]
    lines += [f'{n} = {{segment = "{s}", position = [{", ".join(repr(float(v)) for v in r)}]}}'
              for n, s, r in zip(mmap.names, mmap.segment, mmap.position)]
    (tmp_path / "map.toml").write_text("\n".join(lines) + "\n")
    out = tmp_path / "grasp.csv"
    r = cli("angles", trc, "--marker-map", tmp_path / "map.toml", "--model", "whole-hand", "--hand-length", "185",
            "-o", out)
    assert r.code == 0, r
    rep = json.loads((tmp_path / "grasp.markers.json").read_text())
    assert rep["frames"] == data.time.size and max(rep["residual_rms_mm"].values()) < 0.01
    assert json.loads((tmp_path / "grasp.json").read_text())["hand_length_mm"] == pytest.approx(185.0)
    r = cli("angles", trc, "--marker-map", tmp_path / "map.toml", "--model", "whole-hand", "--hand-length", "185",
            "-o", out)
    assert r.code != 0 and "exists; use --force" in r.err
    r = cli("inverse", out, "--model", "whole-hand", "-o", tmp_path / "inv", "-q")
    assert r.code == 0, r
    r = cli("angles", trc, "--marker-map", tmp_path / "map.toml", "--model", "whole-hand", "--hand-length", "185",
            "-o", out, "--force", "--robust", "0")
    assert r.code == 2 and "--robust must be a positive distance in mm" in r.err and "Traceback" not in r.err
    r = cli("angles", trc, "--marker-map", tmp_path / "map.toml", "--model", "whole-hand", "--hand-length", "185",
            "-o", out, "--force", "--robust", "3", "--no-smooth")
    assert r.code == 0, r
    rob = json.loads((tmp_path / "grasp.markers.json").read_text())["robust"]
    assert rob["index"]["threshold_mm"] == 3.0 and rob["index"]["marker_frames_downweighted"] == 0
    static, _ = _generate(hand, mmap, n=20, seed=4, still=True)
    write_trc(tmp_path / "static.trc", static)
    r = cli("angles", trc, "--marker-map", tmp_path / "map.toml", "--model", "whole-hand", "--hand-length", "185",
            "--calibration", tmp_path / "static.trc", "-o", out, "--force")
    assert r.code == 0, r
    cal = json.loads((tmp_path / "grasp.markers.json").read_text())["calibration"]
    assert cal["frames"] == 20 and max(cal["moved_from_map_mm"].values()) < 1e-6
    r = cli("angles", trc, "--marker-map", tmp_path / "map.toml", "--model", "whole-hand", "--hand-length", "185",
            "--calibration", tmp_path / "static.trc", "--estimate-markers", "-o", out, "--force")
    assert r.code == 2 and "give one" in r.err, r
    r = cli("angles", trc, "--marker-map", tmp_path / "map.toml", "--model", "whole-hand", "--hand-length", "185",
            "--estimate-markers", "--no-smooth", "-o", out, "--force")
    assert r.code == 0, r
    rep = json.loads((tmp_path / "grasp.markers.json").read_text())
    mv = rep["markers_from_movement"]
    assert rep["smoothing"] is None and "pooled" not in rep["method"]
    assert len(mv["rounds_residual_rms_mm"]) == 9 and max(mv["moved_from_map_mm"].values()) < 0.01   # exact map
    # the palm's motion for inverse --palm-motion: the generator turns the palm at 0.4 rad/s about the lab's
    # z (up here) and moves it uniformly, so in the hand frame omega = (0, 0, 0.4), accel = 0, g = (0, 0, -g)
    r = cli("angles", trc, "--marker-map", tmp_path / "map.toml", "--model", "whole-hand", "--hand-length", "185",
            "--palm-motion", tmp_path / "palm.csv", "--lab-up", "z", "-o", out, "--force")
    assert r.code == 0, r
    from handdyn.core.io import read_palm_motion

    pm = read_palm_motion(tmp_path / "palm.csv")
    inner = slice(3, -3)
    # second-order differences of the rotation at 120 Hz: O((omega dt)^2) = 1e-5 relative
    np.testing.assert_allclose(pm.omega[inner], [[0, 0, 0.4]] * (len(pm.time) - 6), atol=1e-5)
    np.testing.assert_allclose(pm.accel[inner], 0.0, atol=1e-5)
    np.testing.assert_allclose(pm.gravity, [[0, 0, -9.80665]] * len(pm.time), atol=1e-9)
    r = cli("angles", trc, "--marker-map", tmp_path / "map.toml", "--model", "whole-hand", "--hand-length", "185",
            "--lab-up", "up", "-o", out, "--force")
    assert r.code == 2 and "--lab-up must be one of" in r.err
    r = cli("inverse", out, "--model", "whole-hand", "--palm-motion", tmp_path / "palm.csv", "-o",
            tmp_path / "inv2", "-q")
    assert r.code == 0, r
    # without palm markers there is no palm pose: an error before anything is written
    (tmp_path / "nopalm.toml").write_text("\n".join(l for l in lines if not l.startswith("palm")) + "\n")
    r = cli("angles", trc, "--marker-map", tmp_path / "nopalm.toml", "--model", "whole-hand", "--hand-length",
            "185", "--palm-motion", tmp_path / "palm2.csv", "-o", tmp_path / "g2.csv")
    assert r.code == 2 and "fewer than three palm markers" in r.err, r.err
    assert not (tmp_path / "g2.csv").exists() and not (tmp_path / "palm2.csv").exists()


@pytest.mark.parametrize("noise_mm", [0.0, 1.0])
def test_opensim_inverse_kinematics_agrees(setup, tmp_path, monkeypatch, noise_mm):
    """The peer check of the marker path: markers generated from the model (palm fixed: OpenSim's ground is
    the palm), written as .trc, solved by ``angles_from_markers`` and by OpenSim's InverseKinematicsTool on
    the exported .osim with the same markers (``hand_to_osim(markers=...)``), equal weights.  Without noise
    both recover the generating angles (0.01 deg); with 1 mm noise they agree with each other within 0.05
    deg RMSE at every joint (both carry the same noise-driven error, which the docs report)."""
    osim = pytest.importorskip("opensim", reason="the PyPI 'opensim' package (test extra) is not installed")
    from handdyn.model.export import hand_to_osim
    from handdyn.model.kinematics import angles_from_markers

    hand, mmap, _, _ = setup
    data, true = _generate(hand, mmap, n=40, noise_m=noise_mm * 1e-3, seed=3)
    # undo the generator's lab motion: the markers in the hand frame
    a = 0.4 * data.time
    R = np.stack([np.stack([np.cos(a), -np.sin(a), 0 * a], -1), np.stack([np.sin(a), np.cos(a), 0 * a], -1),
                  np.stack([0 * a, 0 * a, 1 + 0 * a], -1)], 1)
    p = np.stack([0.3 + 0 * a, 0.1 * data.time, 0.9 + 0 * a], -1)
    local = np.einsum("nji,nkj->nki", R, data.xyz - p[:, None])
    keep = [k for k, s in enumerate(mmap.segment) if s != "palm"]        # the palm is ground in both
    mm = MarkerMap(tuple(mmap.names[k] for k in keep), tuple(mmap.segment[k] for k in keep), mmap.position[keep])
    md = MarkerData(data.time, mm.names, local[:, keep], 120.0)
    trc = write_trc(tmp_path / "m.trc", md)
    model_file = tmp_path / "hand.osim"
    model_file.write_text(hand_to_osim(hand, HL, markers=mm))
    # the per-frame solver against OpenSim's (which is per frame); the smoother is checked on its own
    ours = angles_from_markers(hand, md, mm, HL, iterations=12, smooth=False).angles
    om = osim.Model(str(model_file))       # kept referenced: the tool does not own it (a segfault otherwise)
    ik = osim.InverseKinematicsTool()
    ik.setModel(om)
    ik.setMarkerDataFileName(str(trc))
    ik.setStartTime(float(data.time[0]))
    ik.setEndTime(float(data.time[-1]))
    ik.setOutputMotionFileName(str(tmp_path / "ik.mot"))
    # the tool writes its marker-error table into the results directory and the working directory; keep
    # both inside the test's folder (a stray _ik_marker_errors.sto once landed in the repository)
    ik.setResultsDir(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    tasks = ik.getIKTaskSet()
    for n in mm.names:
        t = osim.IKMarkerTask()
        t.setName(n)
        t.setApply(True)
        t.setWeight(1.0)
        tasks.cloneAndAppend(t)
    ik.set_accuracy(1e-8)
    assert ik.run()
    table = osim.TimeSeriesTable(str(tmp_path / "ik.mot"))
    scale = (np.pi / 180) if table.getTableMetaDataAsString("inDegrees") == "yes" else 1.0
    theirs = np.full(true.shape, np.nan)
    for i, c in enumerate(hand.chains):
        for k, j in enumerate(c.joints):
            theirs[:, i, k] = np.asarray(table.getDependentColumn(f"{c.name}_{j.name}").to_numpy()) * scale
    ex = hand.layout.exists
    rms = lambda x: np.sqrt(np.mean(np.degrees(x)[:, ex] ** 2, axis=0)).max()
    assert rms(ours - theirs) < 0.05
    if noise_mm == 0.0:
        assert rms(ours - true) < 0.01 and rms(theirs - true) < 0.02


def test_calibration_trial_recovers_misplaced_markers(setup):
    """Marker positions off by 2 mm in the map, estimated from a static trial in the neutral posture (1 mm
    noise, 60 frames): the estimates land within 1 mm of the true positions, and the movement's angles
    (noise-free markers) err half as much or less as with the 2 mm-off map (the docs give the numbers)."""
    from handdyn.model.kinematics import angles_from_markers, calibrate_markers

    hand, mmap, data, true = setup
    rng = np.random.default_rng(8)
    off = mmap.position.copy()
    chain_rows = [k for k, s in enumerate(mmap.segment) if s != "palm"]
    d = rng.normal(size=(len(chain_rows), 3))
    off[chain_rows] += 2e-3 * d / np.linalg.norm(d, axis=1, keepdims=True)      # 2 mm, random directions
    wrong = MarkerMap(mmap.names, mmap.segment, off)
    static, _ = _generate(hand, mmap, n=60, noise_m=1e-3, seed=9, still=True)
    cal = calibrate_markers(hand, static, wrong, HL)
    err = np.linalg.norm(cal.markers.position - mmap.position, axis=1)
    assert err.max() < 1e-3, err.max()     # 0.2-0.7 mm: mostly the palm pose from 4 averaged noisy markers
    # the scatter about the mean: the static trial's 1 mm per coordinate (1.7 mm in 3-D)
    assert 1.4 < np.median(list(cal.residual_mm.values())) < 2.0
    assert np.median(list(cal.moved_mm.values())) == pytest.approx(2.0, abs=0.3)
    ex = hand.layout.exists

    def rmse(m):        # the worst joint's RMSE over the movement, deg
        e = np.degrees(angles_from_markers(hand, data, m, HL, iterations=12).angles - true)[:, ex]
        return float(np.sqrt(np.mean(e ** 2, axis=0)).max())
    print("worst-joint RMSE: calibrated", rmse(cal.markers), "2 mm off", rmse(wrong))
    assert rmse(cal.markers) < 0.5 * rmse(wrong)


def test_pose_file_reads_trial_columns_with_the_joints_signs(tmp_path):
    """A calibration posture is read as a trial column is: the model angle is the joint's sign x the value
    (here the index DIP declared with sign -1), in the file's units, within the joint's range; joints not
    named are at 0."""
    from handdyn.core.markers import read_pose

    hand = load_hand_model(overrides={"chains": {"index": {"sign": [1, 1, -1]}}})
    p = tmp_path / "pose.toml"
    p.write_text("[pose]\nindex_pip = 30.0\nindex_dip = 20.0\n")
    pose = read_pose(p, hand)
    assert sorted(pose) == sorted(c.name for c in hand.chains)
    assert pose["index"] == pytest.approx(np.radians([0.0, 30.0, -20.0]))
    assert all(not np.any(v) for k, v in pose.items() if k != "index")
    p.write_text('[pose]\nunits = "rad"\nindex_dip = 0.5\n')
    assert read_pose(p, hand)["index"] == pytest.approx([0.0, 0.0, -0.5])
    p.write_text("[pose]\nindex_pip = 500.0\n")        # a wrong unit or a typo: beyond the joint's range
    with pytest.raises(InputError, match=r"pose\.index_pip: 500\.0 deg is outside the joint's range"):
        read_pose(p, hand)
    p.write_text("[pose\n")
    with pytest.raises(InputError, match="not valid TOML"):
        read_pose(p, hand)
    p.write_text("[posture]\nindex_dip = 1.0\n")
    with pytest.raises(InputError, match=r"no \[pose\] table"):
        read_pose(p, hand)


def test_calibration_in_a_known_posture_other_than_the_neutral_one(setup, tmp_path, cli):
    """A static trial held in a curled posture (every flexion 15-50 deg, ab/adduction 5 deg: a calibration
    jig, a cylinder held still), the map 2 mm off: told the posture (``--calibration-pose``, TOML in trial
    columns and degrees, the model's signs) the estimates land within 1 mm of the true positions, as in the
    neutral posture; taken as the neutral posture instead they land centimetres off.  The report gives the
    posture; a pose without a static trial, an unknown joint and a non-number are one-line errors."""
    from handdyn.core.markers import read_pose
    from handdyn.model.kinematics import calibrate_markers, markers_from_angles

    hand, mmap, data, true = setup
    rng = np.random.default_rng(21)
    C, J = hand.layout.shape
    curl = np.full((C, J), np.nan)
    lines = ["[pose]"]
    for i, c in enumerate(hand.chains):
        for k, j in enumerate(c.joints):
            deg = 5.0 if j.name.endswith("_aa") else float(np.round(rng.uniform(15.0, 50.0), 1))
            curl[i, k] = np.radians(deg)
            lines.append(f"{j.column} = {deg * j.sign!r}")       # a trial column holds sign x model angle
    (tmp_path / "pose.toml").write_text("\n".join(lines) + "\n")
    pose = read_pose(tmp_path / "pose.toml", hand)
    assert all(np.allclose(pose[c.name], curl[i, :c.n_joints]) for i, c in enumerate(hand.chains))
    n = 60
    st = markers_from_angles(hand, mmap, np.repeat(curl[None], n, 0), np.arange(n) / 120.0, HL)
    static = MarkerData(st.time, st.names, st.xyz + rng.normal(0.0, 1e-3, st.xyz.shape), 120.0)
    off = mmap.position.copy()
    rows = [k for k, s in enumerate(mmap.segment) if s != "palm"]
    d = rng.normal(size=(len(rows), 3))
    off[rows] += 2e-3 * d / np.linalg.norm(d, axis=1, keepdims=True)
    wrong = MarkerMap(mmap.names, mmap.segment, off)
    told = np.linalg.norm(calibrate_markers(hand, static, wrong, HL, pose=pose).markers.position - mmap.position,
                          axis=1)
    neutral = np.linalg.norm(calibrate_markers(hand, static, wrong, HL).markers.position - mmap.position, axis=1)
    assert told.max() < 1e-3, told.max()
    assert np.median(neutral[rows]) > 5e-3, np.median(neutral[rows])
    # the command
    trc = write_trc(tmp_path / "grasp.trc", data)
    write_trc(tmp_path / "static.trc", static)
    ml = ["[marker_map]", 'units = "m"', "[markers]"]
    ml += [f'{nm} = {{segment = "{sg}", position = [{", ".join(repr(float(v)) for v in r)}]}}'
           for nm, sg, r in zip(mmap.names, mmap.segment, off)]
    (tmp_path / "map.toml").write_text("\n".join(ml) + "\n")
    base = ("angles", trc, "--marker-map", tmp_path / "map.toml", "--model", "whole-hand", "--hand-length", "185",
            "-o", tmp_path / "grasp.csv", "--force", "--no-smooth")
    r = cli(*base, "--calibration", tmp_path / "static.trc", "--calibration-pose", tmp_path / "pose.toml")
    assert r.code == 0, r
    cal = json.loads((tmp_path / "grasp.markers.json").read_text())["calibration"]
    assert cal["pose"]["file"] == str(tmp_path / "pose.toml")
    j0 = hand.chains[1].joints[1]
    assert cal["pose"]["deg"][j0.column] == pytest.approx(np.degrees(curl[1, 1]) * j0.sign)
    est = np.array([cal["positions_m"][nm] for nm in mmap.names])
    assert np.linalg.norm(est - mmap.position, axis=1).max() < 1e-3
    r = cli(*base, "--calibration-pose", tmp_path / "pose.toml")
    assert r.code == 2 and "give --calibration STATIC too" in r.err and "Traceback" not in r.err
    (tmp_path / "bad.toml").write_text("[pose]\nindex_knuckle = 10.0\n")
    r = cli(*base, "--calibration", tmp_path / "static.trc", "--calibration-pose", tmp_path / "bad.toml")
    assert r.code == 2 and "pose.index_knuckle: not a joint column of the model" in r.err
    assert "bad.toml" in r.err and "Traceback" not in r.err
    (tmp_path / "bad.toml").write_text(f'[pose]\n{j0.column} = "ten"\n')
    r = cli(*base, "--calibration", tmp_path / "static.trc", "--calibration-pose", tmp_path / "bad.toml")
    assert r.code == 2 and f"pose.{j0.column}: a finite number (deg) is needed" in r.err
    (tmp_path / "bad.toml").write_text('[pose]\nunits = "grad"\n')
    r = cli(*base, "--calibration", tmp_path / "static.trc", "--calibration-pose", tmp_path / "bad.toml")
    assert r.code == 2 and "pose.units: 'grad' is not one of deg, rad" in r.err


def test_marker_positions_from_the_movement_when_no_static_trial_exists():
    """Every non-palm marker 3 mm off in the map, no static trial, 1 mm noise: estimated from the movement
    (alternating least squares, the map as prior) the markers' residual falls to the noise's level, the
    estimates land closer to the true positions, and the angles' course (each joint's RMSE about its mean
    offset) improves.  Each chain's last segment keeps the map's rotation about its joint (the movement
    cannot tell it from the DIP's zero), so the DIP's zero is the map's."""
    from handdyn.model.export import placed_chains
    from handdyn.model.kinematics import angles_from_markers, calibrate_markers_from_movement

    hand = load_hand_model("whole-hand")
    mmap = _marker_set(hand)
    data, true = _generate(hand, mmap, n=120, noise_m=1e-3, seed=5)
    rng = np.random.default_rng(11)
    rows = [k for k, s in enumerate(mmap.segment) if s != "palm"]
    off = mmap.position.copy()
    d = rng.normal(size=(len(rows), 3))
    off[rows] += 3e-3 * d / np.linalg.norm(d, axis=1, keepdims=True)
    wrong = MarkerMap(mmap.names, mmap.segment, off)
    cal, hl, history = calibrate_markers_from_movement(hand, data, wrong, HL)
    assert hl == HL and len(history) == 9
    assert history[-1] < 0.6 * history[0] and history[-1] < 2.0          # mm; 1 mm noise is 1.6 mm in 3-D
    err_map = np.linalg.norm(off - mmap.position, axis=1)[rows]
    err_cal = np.linalg.norm(cal.markers.position - mmap.position, axis=1)[rows]
    assert np.median(err_cal) < 0.5 * np.median(err_map)
    ex = hand.layout.exists

    def course(m):
        e = np.degrees(angles_from_markers(hand, data, m, HL, iterations=12).angles - true)[:, ex]
        return float(np.sqrt(np.mean((e - e.mean(axis=0)) ** 2, axis=0)).max())
    assert course(cal.markers) < 0.75 * course(wrong)
    # the gauge: the distal markers' net turn about the DIP axis, estimate against map, is zero
    for c, sc in placed_chains(hand, HL):
        ks = [k for k, s in enumerate(mmap.segment) if s == f"{c.name}.{c.segments[-1].name}"]
        u = np.asarray(sc.axis[-1], float)
        u = u if sc.rotation is None else np.asarray(sc.rotation[-1]).T @ u
        u /= np.linalg.norm(u)
        rn = cal.markers.position[ks] - np.outer(cal.markers.position[ks] @ u, u)
        rp = off[ks] - np.outer(off[ks] @ u, u)
        assert abs(np.arctan2(np.sum(np.cross(rn, rp) @ u), np.sum(rn * rp))) < 1e-9


def test_robust_fit_resists_marker_glitches():
    """Glitches (one finger marker jumping 20 mm in 5 % of the frames, as the 22 mm jump of m06 in the real
    data) on 0.5 mm of noise: plain least squares pulls the chain's angles toward them, the robust fit
    (Cauchy weights, scale 3 mm) barely notices them (its RMSE over the glitch frames less than a third of
    the plain fit's, and near the fit without glitches); it counts what it down-weighted.  Without glitches the
    robust fit is as accurate as the plain one (within 10 %)."""
    from handdyn.model.kinematics import angles_from_markers

    hand = load_hand_model("whole-hand")
    mmap = _marker_set(hand)
    data, true = _generate(hand, mmap, n=80, noise_m=5e-4, seed=7)
    rng = np.random.default_rng(3)
    k = mmap.names.index(next(n for n, s in zip(mmap.names, mmap.segment) if s == "index.middle"))
    bad = rng.choice(data.time.size, 4, replace=False)
    xyz = data.xyz.copy()
    jump = rng.normal(size=(bad.size, 3))
    xyz[bad, k] += 0.020 * jump / np.linalg.norm(jump, axis=1, keepdims=True)
    glitchy = MarkerData(data.time, data.names, xyz, data.rate_hz)
    i = hand.chain_names.index("index")
    J = hand.chains[i].n_joints
    kw = dict(iterations=12, smooth=False)

    def rmse(res, rows):
        return float(np.sqrt(np.mean(np.degrees(res.angles[rows, i, :J] - true[rows, i, :J]) ** 2)))

    clean = angles_from_markers(hand, data, mmap, HL, **kw)
    plain = angles_from_markers(hand, glitchy, mmap, HL, **kw)
    robust = angles_from_markers(hand, glitchy, mmap, HL, robust_mm=3.0, **kw)
    assert plain.robust == {} and robust.robust["index"]["threshold_mm"] == 3.0
    assert robust.robust["index"]["marker_frames_downweighted"] >= bad.size
    assert robust.robust["index"]["max_distance_mm"] > 10.0
    assert rmse(plain, bad) > 3.0, rmse(plain, bad)
    assert rmse(robust, bad) < rmse(plain, bad) / 3, (rmse(robust, bad), rmse(plain, bad))
    assert rmse(robust, bad) < 2 * rmse(clean, bad) + 0.5
    # without glitches the robust fit is as accurate as plain least squares (its weights differ a little
    # within the noise, so the per-frame angles move within the noise, not beyond it)
    both = angles_from_markers(hand, data, mmap, HL, robust_mm=3.0, **kw)
    ex = hand.layout.exists
    err = lambda r: np.sqrt(np.nanmean(np.degrees(r.angles - true)[:, ex] ** 2, axis=0))     # noqa: E731
    assert err(both).max() < 1.1 * err(clean).max() and err(both).mean() < 1.1 * err(clean).mean()
