"""The whole-hand model file (issue 20, item 1): the thumb and MCP ab/adduction, on all 23 glove channels.

1. ``whole-hand`` loads by name and by path: five chains of four joints (thumb CMC flexion/extension and
   ab/adduction, MCP and IP flexion; digits 2-5 MCP ab/adduction and flexion, PIP and DIP flexion), the
   20 glove columns its joints read and the three it reads but does not model, a massless link between the
   two axes of each 2-axis joint.
2. The geometry is the cited one: the thumb's CMC axes 87 deg apart and 4.6 mm apart (non-orthogonal,
   non-intersecting), the MCP axes of the fingers perpendicular and intersecting, the segments the
   anthropometry rule's truncated cones (the thumb's own row), the bases where the file places them.
3. Whole-hand inverse dynamics (and mass matrix, forward dynamics) equal Pinocchio's and MuJoCo's, loaded
   from the URDF and MJCF that handdyn.model.export writes from the same model (the whole hand as one tree,
   and each chain alone), to 1e-9 relative on random states, with and without gravity.
4. The format's new keys (massless_segments, [] origins, base_origin_fraction, [hand] unmodelled_columns)
   reject bad values with the file and the key; the seed's model and layout are unchanged by them.
"""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from handdyn.core import chain as gen
from handdyn.core.anthropometry import cone_properties
from handdyn.core.layout import SEED_LAYOUT
from handdyn.core.parameters import bundled_model_path
from handdyn.errors import ModelFileError
from handdyn.model import hand_to_mjcf, hand_to_urdf, load_hand_model, to_mjcf, to_urdf

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import peers  # noqa: E402
from generated_models import DISABLE_SEED  # noqa: E402

HAND_M = 0.1814
COLUMNS = ("thumb_rot", "thumb_abd", "thumb_mcp", "thumb_ip",
           *(f"{d}_{j}" for d in ("index", "middle", "ring", "little") for j in ("abd", "mcp", "pip", "dip")))


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.fixture(scope="module")
def hand():
    return load_hand_model("whole-hand")


# ----------------------------------------------------------------------------------------------- structure
def test_loads_by_name_and_by_path(hand):
    p = bundled_model_path("whole-hand")
    assert p.is_file() and p.name == "whole_hand.toml"
    assert load_hand_model(p).chains == hand.chains
    assert hand.chain_names == ("thumb", "index", "middle", "ring", "little")
    assert hand.joints_per_chain == (4, 4, 4, 4, 4)
    assert set(hand.columns) == set(COLUMNS) and len(hand.columns) == 20
    assert hand.unmodelled_columns == ("palm_arch", "wrist_pitch", "wrist_yaw")
    assert hand.chain("thumb").joint_names == ("cmc_fe", "cmc_aa", "mcp", "ip")
    assert hand.chain("index").joint_names == ("mcp_aa", "mcp", "pip", "dip")
    for c in hand.chains:
        assert [s.rule for s in c.segments] == ["massless", "anthropometry", "anthropometry", "anthropometry"]
        assert not c.is_planar_three_link()
        # Stage II: digits 2-5 through the finger network with their ab/adduction torque, the thumb has none
        if c.name == "thumb":
            assert c.tendon_network is None
        else:
            assert c.tendon_network == "finger-abduction" and c.network_joints == ("abd", "mcp", "pip", "dip")
            assert c.network_signs == (-1, 1, 1, 1)
    with pytest.raises(ModelFileError, match="whole-hand"):
        bundled_model_path("no-such-hand")


def test_a_file_of_the_same_name_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "whole-hand").write_text("[chains.ring]\nenabled = false\n", encoding="utf-8")
    assert load_hand_model("whole-hand").chain_names == ("index", "middle", "little")


def test_thumb_cmc_axes_are_skew_and_apart(hand):
    sc = hand.serial_chain("thumb", HAND_M)
    fe, aa = sc.axis[0], sc.axis[1]          # both in the massless link's frame (identity rotation there)
    assert np.degrees(np.arccos(np.dot(fe, aa))) == pytest.approx(87.0, abs=1e-9)
    # distance between the two axis lines: |(p1 - p0) . (fe x aa)| / |fe x aa|
    n = np.cross(fe, aa)
    d = abs(np.dot(sc.origin[1] - sc.origin[0], n)) / np.linalg.norm(n)
    assert d == pytest.approx(0.0046, abs=1e-12)
    # the fingers' MCP: perpendicular axes through one point
    ic = hand.serial_chain("index", HAND_M)
    assert np.dot(ic.axis[0], ic.axis[1]) == 0.0 and np.all(ic.origin[1] == 0.0)


def test_segments_follow_the_anthropometry_rule(hand):
    a = hand.parameters.raw["anthropometry"]
    for c in hand.chains:
        seg = hand.segment_arrays(c, HAND_M)
        lf, rf = a["segment_length_fraction"][c.name], a["radius_fraction"][c.name]
        assert seg["mass"][0] == 0.0 and seg["length"][0] == 0.0 and not np.any(seg["inertia"][0])
        for k in range(3):
            m, z, it = cone_properties(HAND_M * lf[k], HAND_M * rf[k], HAND_M * rf[k + 1], hand.density)
            assert seg["mass"][k + 1] == pytest.approx(float(m), rel=1e-14)
            assert seg["com"][k + 1, 0] == pytest.approx(float(z), rel=1e-14)
            assert seg["inertia"][k + 1, 2, 2] == pytest.approx(float(it), rel=1e-14)
    # the digits' rows are the seed's: the proximal, middle, distal phalanges of the planar model
    seed = load_hand_model()
    for d in ("index", "middle", "ring", "little"):
        assert np.array_equal(hand.segment_arrays(hand.chain(d), HAND_M)["mass"][1:],
                              seed.segment_arrays(seed.chain(d), HAND_M)["mass"])
    thumb = hand.segment_arrays(hand.chain("thumb"), 0.19)
    assert np.allclose(thumb["length"][1:], 0.19 * np.array([0.251, 0.196, 0.158]))


def test_bases_scale_with_the_hand(hand):
    c = hand.chain("middle")
    assert np.allclose(c.base_position(0.2), [0.2 * 0.446, 0.0, 0.0])
    # a digit's chain frame: y dorsal (hand z), flexion axis -z (hand +y, radial)
    r = c.base_rotation()
    assert np.allclose(r @ [0, 1, 0], [0, 0, 1]) and np.allclose(r @ [0, 0, -1], [0, 1, 0])


# ------------------------------------------------------------------------------- against Pinocchio, MuJoCo
def _engines(urdf, mjcf, gravity):
    pin = pytest.importorskip("pinocchio", reason="Pinocchio (package pin) is not installed")
    mujoco = pytest.importorskip("mujoco", reason="MuJoCo (package mujoco) is not installed")
    pm = pin.buildModelFromXML(urdf)
    pm.gravity.linear[:] = gravity
    mm = mujoco.MjModel.from_xml_string(mjcf)
    return pin, pm, pm.createData(), mujoco, mm, mujoco.MjData(mm)


@pytest.mark.parametrize("with_gravity", [False, True])
def test_whole_hand_dynamics_equal_pinocchio_and_mujoco(hand, with_gravity):
    """The whole hand as one tree (palm fixed): our per-chain dynamics, each with gravity turned into its
    base frame, against the engines' 20-DOF model; the engines order the joints their own way (by name here)."""
    g = np.array([0.8, -2.6, -9.4]) if with_gravity else np.zeros(3)
    pin, pm, pd, mujoco, mm, md = _engines(hand_to_urdf(hand, HAND_M), hand_to_mjcf(hand, HAND_M, gravity=g), g)
    names = [f"{c.name}_{j.name}" for c in hand.chains for j in c.joints]
    assert pm.nv == 20 and mm.nv == 20
    ip = np.array([pm.joints[pm.getJointId(n)].idx_v for n in names])
    im = np.array([mm.jnt_dofadr[mujoco.mj_name2id(mm, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names])

    def to(idx, x):
        y = np.zeros(20)
        y[idx] = x
        return y

    chains = [hand.serial_chain(i, HAND_M) for i in range(hand.n_chains)]
    gs = [c.base_rotation().T @ g if with_gravity else None for c in hand.chains]
    rng = np.random.default_rng(20 + with_gravity)
    for _ in range(8):
        q, v, a = rng.uniform(-1.2, 1.2, 20), rng.normal(0, 4, 20), rng.normal(0, 40, 20)
        tau_rand = rng.normal(0, 2e-3, 20)
        ours = np.concatenate([np.asarray(gen.inverse_dynamics(q[4 * i:4 * i + 4], v[4 * i:4 * i + 4],
                                                               a[4 * i:4 * i + 4], c, gravity=gi))
                               for i, (c, gi) in enumerate(zip(chains, gs))])
        assert _rel(ours, peers.pin_inverse(pm, pd, to(ip, q), to(ip, v), to(ip, a))[ip]) < 1e-9
        assert _rel(ours, peers.mj_inverse(mm, md, to(im, q), to(im, v), to(im, a))[im]) < 1e-9
        fd = np.concatenate([np.asarray(gen.forward_dynamics(q[4 * i:4 * i + 4], v[4 * i:4 * i + 4],
                                                             tau_rand[4 * i:4 * i + 4], c, gravity=gi))
                             for i, (c, gi) in enumerate(zip(chains, gs))])
        assert _rel(fd, peers.pin_forward(pm, pd, to(ip, q), to(ip, v), to(ip, tau_rand))[ip]) < 1e-9
        assert _rel(fd, peers.mj_forward(mm, md, to(im, q), to(im, v), to(im, tau_rand))[im]) < 1e-9
        M = peers.pin_mass_matrix(pm, pd, to(ip, q))[np.ix_(ip, ip)]
        for i, c in enumerate(chains):
            s = slice(4 * i, 4 * i + 4)
            assert _rel(gen.mass_matrix(q[s], c), M[s, s]) < 1e-9
            assert not np.any(M[s, np.r_[0:4 * i, 4 * i + 4:20]])        # the chains do not couple


@pytest.mark.parametrize("name", ["thumb", "index", "little"])
def test_each_chain_alone_equals_pinocchio_and_mujoco(hand, name):
    sc = hand.serial_chain(name, HAND_M)
    g = np.array([0.0, -9.81, 0.0])
    _, pm, pd, _, mm, md = _engines(to_urdf(sc), to_mjcf(sc, g), g)
    rng = np.random.default_rng(len(name))
    for _ in range(8):
        q, v, a = rng.uniform(-1.2, 1.2, 4), rng.normal(0, 4, 4), rng.normal(0, 40, 4)
        ours = np.asarray(gen.inverse_dynamics(q, v, a, sc, gravity=g))
        assert _rel(ours, peers.pin_inverse(pm, pd, q, v, a)) < 1e-9
        assert _rel(ours, peers.mj_inverse(mm, md, q, v, a)) < 1e-9


# ------------------------------------------------------------------------------------------- the format
TWO_AXIS = """
[chains.f]
citation = "generated test chain"
joints = ["aa", "fl", "p"]
segments = ["link", "prox", "dist"]
columns = ["f_aa", "f_fl", "f_p"]
axis = [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]
anthropometry = "index"
massless_segments = ["link"]
"""


def _write(tmp_path, text, name="m.toml"):
    p = tmp_path / name
    p.write_text(DISABLE_SEED + textwrap.dedent(text), encoding="utf-8")
    return p


#: the same with a segment more: valid against the index row (3 segments with mass, 4 radii)
FOUR_AXIS = """
[chains.f]
citation = "generated test chain"
joints = ["aa", "fl", "p", "q"]
segments = ["link", "prox", "mid", "dist"]
columns = ["f_aa", "f_fl", "f_p", "f_q"]
axis = [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]
anthropometry = "index"
massless_segments = ["link"]
"""


def test_massless_link_takes_no_row_entry(tmp_path):
    # the index row has 3 lengths and 4 radii, but this chain has only 2 segments with mass
    with pytest.raises(ModelFileError) as e:
        load_hand_model(_write(tmp_path, TWO_AXIS))
    assert "segment_length_fraction.index" in str(e.value) and "2 lengths" in str(e.value)
    m = load_hand_model(_write(tmp_path, FOUR_AXIS))
    assert [s.rule for s in m.chains[0].segments] == ["massless", "anthropometry", "anthropometry", "anthropometry"]
    seed = load_hand_model()
    assert np.array_equal(m.segment_arrays(m.chains[0], HAND_M)["mass"][1:],
                          seed.segment_arrays(seed.chain("index"), HAND_M)["mass"])


BAD = [
    ('massless_segments = ["knuckle"]', "chains.f.massless_segments", "not one of the chain's segments"),
    ('massless_segments = ["dist"]', "chains.f.massless_segments", "last segment"),
    ('massless_segments = "link"', "chains.f.massless_segments", "list"),
    ('origin_m = [[], [0.01], [], []]', "chains.f.origin_m[1]", "3 numbers"),
    ('origin_m = [[], []]', "chains.f.origin_m", "4 entries"),
    ('base_origin_fraction = [0.4, 0.1]', "chains.f.base_origin_fraction", "3 numbers"),
    ('base_origin_fraction = [0.4, 0.1, 0.0]\nbase_origin_m = [0.0, 0.0, 0.0]', "chains.f.base_origin_fraction",
     "both"),
]


@pytest.mark.parametrize("line, key, why", BAD, ids=[f"{i}-" + b[0].split(" =")[0] for i, b in enumerate(BAD)])
def test_bad_new_keys_name_file_and_key(tmp_path, line, key, why):
    field = line.split("=")[0].strip()
    body = "\n".join(ln for ln in textwrap.dedent(FOUR_AXIS).strip().splitlines() if not ln.startswith(field + " "))
    with pytest.raises(ModelFileError) as e:
        load_hand_model(_write(tmp_path, body + "\n" + line + "\n", "bad.toml"))
    assert key in str(e.value) and "bad.toml" in str(e.value) and why in str(e.value)


def test_empty_origin_entries_keep_the_default(hand):
    sc = hand.serial_chain("thumb", HAND_M)
    L = hand.segment_arrays(hand.chain("thumb"), HAND_M)["length"]
    assert np.allclose(sc.origin, [[0, 0, 0], [0.0046, 0, 0], [L[1], 0, 0], [L[2], 0, 0]], rtol=0, atol=0)


@pytest.mark.parametrize("text, why", [
    ('[hand]\ncitation = "x"\nunmodelled_columns = ["index_mcp"]\n', "a joint reads"),
    ('[hand]\ncitation = "x"\nunmodelled_columns = ["time"]\n', "a joint reads"),
    ('[hand]\ncitation = "x"\ncolumns = ["a"]\n', "not a key of [hand]"),
    ('[hand]\nunmodelled_columns = ["palm_arch"]\n', "citation"),
])
def test_bad_hand_table(tmp_path, text, why):
    p = tmp_path / "bad.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(ModelFileError) as e:
        load_hand_model(p)
    assert why in str(e.value) and "bad.toml" in str(e.value)


def test_the_seed_layout_is_unchanged():
    seed = load_hand_model()
    lay = seed.layout
    assert lay == SEED_LAYOUT and lay.ranges_deg is None and lay.unmodelled == () and seed.unmodelled_columns == ()
    whole = load_hand_model("whole-hand").layout
    assert whole.unmodelled == ("palm_arch", "wrist_pitch", "wrist_yaw")
    assert whole.column_range_deg("index_abd") == (-60.0, 60.0) and whole.column_range_deg("index_mcp") == (-90.0, 150.0)
