"""The hand as data (handdyn.model, issue 19 item 1).

1. The seed's hand is the default model file: its chains give exactly (bit for bit) the segments and chain
   parameters the stages used before the model existed, and its generic serial chains have the closed
   form's dynamics (1e-12).
2. Generated models written as model-file text (a planar 2-joint, a planar 4-joint and a 3-D chain with a
   2-axis base joint, offset origins and a fixed rotation) load, and their dynamics agree with Pinocchio
   loaded from the URDF and MuJoCo loaded from the MJCF that handdyn.model.export writes from the same
   model (1e-9 relative).
3. A bad model file names the file and the key.
"""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from handdyn.core import chain as gen
from handdyn.core import dynamics as cf
from handdyn.core.anthropometry import hand_segments
from handdyn.core.parameters import DIGITS, JOINT_COLUMNS, load_model
from handdyn.errors import ModelFileError
from handdyn.model import load_hand_model, to_mjcf, to_urdf

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import peers  # noqa: E402
from generated_models import DISABLE_SEED, PLANAR2, PLANAR4, SPATIAL  # noqa: E402

HAND_M = 0.1814


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


# ------------------------------------------------------------------------------------------- seed hand
def test_seed_hand_is_the_default_model_file():
    m = load_hand_model()
    assert m.chain_names == DIGITS
    assert m.joints_per_chain == (3, 3, 3, 3)
    assert m.columns == JOINT_COLUMNS
    assert m.is_planar()
    assert all(c.tendon_network == "finger" for c in m.chains)


@pytest.mark.parametrize("breadth", [None, 0.0841])
def test_seed_segments_bit_identical(breadth):
    params = load_model()
    seg = hand_segments(params, HAND_M, breadth)
    scale = 1.0 if breadth is None else breadth / (params.raw["anthropometry"]["breadth_to_length_ratio"] * HAND_M)
    cp = load_hand_model().planar_params(HAND_M, scale)
    for got, want in zip(cp, (seg.length, seg.mass, seg.com, seg.inertia)):
        assert np.array_equal(got, np.asarray(want))


def test_seed_generic_chain_equals_closed_form():
    m = load_hand_model()
    cp = m.planar_params(HAND_M)
    sc = m.serial_chains(HAND_M)
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.3, 1.5, (50, 4, 3))
    dq = rng.normal(0, 5, (50, 4, 3))
    ddq = rng.normal(0, 50, (50, 4, 3))
    assert _rel(gen.mass_matrix(q, sc), cf.mass_matrix(q, cp)) < 1e-12
    # closed form: M ddq = V + tau, V = -b
    tau_cf = np.einsum("...ij,...j->...i", cf.mass_matrix(q, cp), ddq) - cf.bias(q, dq, cp)
    assert _rel(gen.inverse_dynamics(q, dq, ddq, sc), tau_cf) < 1e-12


# ------------------------------------------------------------------------------------- generated models




def _load(tmp_path, body: str, name: str = "m.toml"):
    p = tmp_path / name
    p.write_text(DISABLE_SEED + textwrap.dedent(body), encoding="utf-8")
    return load_hand_model(p)


@pytest.fixture(params=["planar 2", "planar 4", "3-D"])
def generated(request, tmp_path):
    body = {"planar 2": PLANAR2, "planar 4": PLANAR4, "3-D": SPATIAL}[request.param]
    m = _load(tmp_path, body)
    assert m.n_chains == 1 and not m.is_planar()
    return m


def test_generated_model_structure(generated):
    c = generated.chains[0]
    sc = generated.serial_chain(0, HAND_M)
    J = c.n_joints
    assert sc.origin.shape == (J, 3) and sc.inertia.shape == (J, 3, 3)
    assert np.allclose(np.linalg.norm(sc.axis, axis=-1), 1.0)
    # default origins: the parent's distal end; explicit ones as written
    for k, j in enumerate(c.joints):
        want = j.origin if j.origin is not None else ((c.segments[k - 1].length, 0, 0) if k else (0, 0, 0))
        assert np.allclose(sc.origin[k], want, rtol=0, atol=0)


def _peer_models(chain, gravity):
    pin = pytest.importorskip("pinocchio", reason="Pinocchio (package pin) is not installed")
    mujoco = pytest.importorskip("mujoco", reason="MuJoCo (package mujoco) is not installed")
    pm = pin.buildModelFromXML(to_urdf(chain))
    pm.gravity.linear[:] = gravity
    mm = mujoco.MjModel.from_xml_string(to_mjcf(chain, gravity))
    return pm, pm.createData(), mm, mujoco.MjData(mm)


@pytest.mark.parametrize("with_gravity", [False, True])
def test_generated_model_against_pinocchio_and_mujoco(generated, with_gravity):
    sc = generated.serial_chain(0, HAND_M)
    J = sc.axis.shape[0]
    g = np.array([0.8, -9.6, -1.7]) if with_gravity else np.zeros(3)
    pm, pd, mm, md = _peer_models(sc, g)
    assert pm.nq == J and mm.nv == J
    rng = np.random.default_rng(J + 10 * with_gravity)
    for _ in range(8):
        q, v, a = rng.uniform(-1, 1, J), rng.normal(0, 4, J), rng.normal(0, 40, J)
        ours = np.asarray(gen.inverse_dynamics(q, v, a, sc, gravity=g if with_gravity else None))
        assert _rel(ours, peers.pin_inverse(pm, pd, q, v, a)) < 1e-9
        assert _rel(ours, peers.mj_inverse(mm, md, q, v, a)) < 1e-9
        assert _rel(gen.mass_matrix(q, sc), peers.pin_mass_matrix(pm, pd, q)) < 1e-9
        tau = rng.normal(0, 1e-3, J)
        fd = np.asarray(gen.forward_dynamics(q, v, tau, sc, gravity=g if with_gravity else None))
        assert _rel(fd, peers.pin_forward(pm, pd, q, v, tau)) < 1e-9
        assert _rel(fd, peers.mj_forward(mm, md, q, v, tau)) < 1e-9


def test_joint_names_reach_the_exported_files(tmp_path):
    m = _load(tmp_path, SPATIAL)
    c = m.chains[0]
    urdf = to_urdf(m.serial_chain(0, HAND_M), name=c.name, joint_names=c.joint_names)
    mjcf = to_mjcf(m.serial_chain(0, HAND_M), name=c.name, joint_names=c.joint_names)
    for j in c.joint_names:
        assert f'name="{j}"' in urdf and f'name="{j}"' in mjcf


# ------------------------------------------------------------------------------------------ bad files
BAD = [
    ('axis = [[0.0, 0.0, 1.0]]', "chains.two.axis"),
    ('axis = [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]', "chains.two.axis[0]"),
    ('columns = ["two_a"]', "chains.two.columns"),
    ('sign = [1, 2]', "chains.two.sign[1]"),
    ('inertia_kgm2 = [[[1e-7, 0, 0], [0, 4e-6, 0], [0, 0, 9e-6]], [[5e-8, 0, 0], [0, 9e-7, 0], [0, 0, 9e-7]]]',
     "chains.two.inertia_kgm2[0]"),
    ('colour = "red"', "chains.two.colour"),
    ('range_deg = [[10.0, -10.0], [0.0, 90.0]]', "chains.two.range_deg[0]"),
    ('tendon_network = "finger"', "chains.two.tendon_network"),
    # the 2-joint chain has no 'finger-abduction' mapping of its own, and a mapping needs a network
    ('tendon_network = "finger-abduction"', "chains.two.network_joints"),
    ('network_joints = ["mcp", "pip"]', "chains.two.network_joints"),
]


@pytest.mark.parametrize("line, key", BAD, ids=[k for _, k in BAD])
def test_bad_chain_names_file_and_key(tmp_path, line, key):
    field = line.split("=")[0].strip()
    lines = [ln for ln in PLANAR2.strip().splitlines() if not ln.startswith(field + " ")]
    p = tmp_path / "bad.toml"
    p.write_text(DISABLE_SEED + "\n".join(lines + [line]) + "\n", encoding="utf-8")
    with pytest.raises(ModelFileError) as e:
        load_hand_model(p)
    assert key in str(e.value) and "bad.toml" in str(e.value)


def test_missing_citation_and_duplicate_column(tmp_path):
    p = tmp_path / "nocite.toml"
    p.write_text(DISABLE_SEED + PLANAR2.replace('citation = "generated test chain"\n', ""), encoding="utf-8")
    with pytest.raises(ModelFileError, match="citation"):
        load_hand_model(p)
    p = tmp_path / "dup.toml"
    p.write_text(PLANAR2 + PLANAR4.replace('"four_a"', '"two_a"'), encoding="utf-8")
    with pytest.raises(ModelFileError, match="two_a"):
        load_hand_model(p)


def test_declared_chains_replace_the_seed(tmp_path):
    """A file that declares a chain (a [chains.<name>] table with joints) declares the whole hand: the seed's
    fingers are left out without enabled = false; tables without joints amend the default chains."""
    p = tmp_path / "own.toml"
    p.write_text(PLANAR2, encoding="utf-8")
    assert load_hand_model(p).chain_names == ("two",)
    p.write_text(DISABLE_SEED + PLANAR2, encoding="utf-8")          # the explicit form says the same
    assert load_hand_model(p).chain_names == ("two",)
    p.write_text("[chains.ring]\nenabled = false\n", encoding="utf-8")
    assert load_hand_model(p).chain_names == ("index", "middle", "little")
    p.write_text("[chains.index]\nsign = [1, 1, -1]\n", encoding="utf-8")
    m = load_hand_model(p)
    assert m.chain_names == DIGITS and m.chain("index").joints[2].sign == -1
    import tomllib

    assert load_hand_model(overrides=tomllib.loads(PLANAR2)).chain_names == ("two",)     # the same for a mapping


def test_anthropometry_row_must_match_the_joints(tmp_path):
    p = tmp_path / "rows.toml"
    p.write_text('[chains.index]\njoints = ["mcp", "pip"]\nsegments = ["a", "b"]\ncolumns = ["index_mcp", "index_pip"]\n'
                 'axis = [[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]\ntendon_network = "finger"\n', encoding="utf-8")
    with pytest.raises(ModelFileError) as e:
        load_hand_model(p)
    assert "chains.index" in str(e.value) or "segment_length_fraction.index" in str(e.value)


# ----------------------------------------------------------------------------- trials read by a model's layout
def test_trial_read_against_a_models_layout(tmp_path):
    from handdyn.core.io import read_trial
    from handdyn.core.signal import prepare_kinematics

    # the flexion-phase rule sums the joints [phase_cut] names (the seed: mcp + pip), here a + b
    m = _load(tmp_path, PLANAR2 + PLANAR4 + '[phase_cut]\njoints = ["a", "b"]\n')
    lay = m.layout
    assert lay.shape == (2, 4) and lay.exists.sum() == 6
    t = np.arange(0, 1.5, 1 / 100)
    ramp = 40 * (1 - np.cos(np.pi * np.clip(t / 1.0, 0, 1))) / 2
    cols = {"two_a": ramp, "two_b": 0.5 * ramp, "four_a": ramp, "four_b": ramp, "four_c": -0.3 * ramp,
            "four_d": 0.2 * ramp}
    csv = tmp_path / "gen.csv"
    csv.write_text("time," + ",".join(cols) + "\n" + "\n".join(
        f"{t[i]:.4f}," + ",".join(f"{v[i]:.6f}" for v in cols.values()) for i in range(t.size)) + "\n")
    tr = read_trial(csv, hand_length_mm=180, layout=lay)
    assert tr.angles.shape == (t.size, 2, 4)
    assert tr.present.tolist() == [[True, True, False, False], [True, True, True, True]]
    # the model's sign: four_c is declared with sign -1
    assert np.allclose(np.degrees(tr.angles[:, 1, 2]), 0.3 * ramp, atol=1e-6)
    assert tr.digits_complete == ("two", "four")
    assert set(tr.angles_deg_table()) == set(cols) and np.allclose(tr.angles_deg_table()["four_c"], cols["four_c"],
                                                                  atol=1e-6)
    kin = prepare_kinematics(tr, m.parameters, cut="auto")
    assert kin.theta.shape[1:] == (2, 4) and kin.complete_digits() == [0, 1]
    assert kin.info["cut"]["status"] == "ok"
    # the seed's columns are unknown to this model: the error names the model's columns
    bad = tmp_path / "seed.csv"
    bad.write_text("time,index_mcp\n0,1\n")
    with pytest.raises(Exception) as e:
        read_trial(bad, hand_length_mm=180, layout=lay)
    assert "two_a" in str(e.value)
