"""Shared timing (issue 23): the digits of a hand share onset and time functions, each keeps its gains."""

from __future__ import annotations

import numpy as np
import pytest

from handdyn.core.anthropometry import hand_segments
from handdyn.core.dynamics import ChainParams
from handdyn.core.parameters import load_model
from handdyn.errors import InputError
from handdyn.model import load_hand_model
from handdyn.stage1.shared_timing import (SharedTimingIdentifier, inputs_per_hand, joint_roles, project,
                                          shared_timing_weights)
from handdyn.stage1.synthetic import make_synthetic_trials, synthetic_kinematics


@pytest.mark.parametrize("by_joint", [True, False])
def test_the_map_shares_alpha_and_beta_and_frees_every_gain(by_joint):
    D, J = 4, 3
    W = shared_timing_weights(D, J, by_joint)
    k = (2 * J if by_joint else 2) + 4 * D * J
    assert W.shape == (6 * D * J, k) and set(np.unique(W)) == {0.0, 1.0}
    assert np.all(W.sum(axis=1) == 1)                       # every log-parameter is set by exactly one input
    z = np.random.default_rng(0).normal(size=k)
    p = (W @ z).reshape(D, 6, J)
    assert np.all(p[:, 4:] == p[:1, 4:])                     # alpha and beta equal in every digit
    if not by_joint:
        assert np.all(p[:, 4:] == p[:1, 4:, :1])             # ... and in every joint
    gains = p[:, :4].ravel()
    assert len(np.unique(gains)) == 4 * D * J                 # the gains are free
    np.testing.assert_allclose(project(W @ z, W), z, atol=1e-12)
    # the projection of a hand that does not share its timing averages the digits' log alpha / log beta
    x = np.random.default_rng(1).normal(size=6 * D * J)
    zx = project(x, W).reshape(-1)
    np.testing.assert_allclose(zx[:J] if by_joint else zx[:1],
                               x.reshape(D, 6, J)[:, 4].mean(0) if by_joint else x.reshape(D, 6, J)[:, 4].mean(),
                               atol=1e-12)
    # every number of the hand counts: fitted inputs, the shared onset, D window ends, 4DJ recorded states
    assert inputs_per_hand(D, J, by_joint) == k + 1 + D + 4 * D * J


@pytest.mark.slow
def test_shared_timing_tracks_hands_that_share_it_and_not_those_that_do_not():
    """Generated 4-digit hands (0.5 deg noise) whose digits share alpha and beta per joint are tracked within
    the noise by 54 inputs (instead of 72) with every digit's alpha and beta equal and one onset; hands drawn
    with each digit's own timing are tracked markedly worse (the hypothesis can lose)."""
    model = load_model()
    chain = ChainParams.from_segments(hand_segments(model, 0.19))
    rm = {}
    for shared in (True, False):
        trials = make_synthetic_trials(3, seed=3, model=model, shared_timing=shared, noise_deg=0.5,
                                        T_range=(1.0, 1.0))      # one window length: one compiled fit
        kins = [synthetic_kinematics(st, model) for st in trials]
        fits = SharedTimingIdentifier(model=model).fit_many(kins, [chain] * len(kins))
        for st, f in zip(trials, fits):
            assert f.params_.shape == (4, 6, 3) and f.n_inputs_ == 54 and f.result_.success
            assert f.strokes_.shape == (4, 0, 5) and np.array_equal(f.single_stroke_rmse_deg_, f.rmse_deg_)
            assert np.all(f.onset_index_ == f.onset_index_[0])
            np.testing.assert_allclose(f.params_[:, 4:], np.broadcast_to(f.params_[:1, 4:], (4, 2, 3)), rtol=1e-12)
            if shared:
                assert np.all(st.params[:, 4:] == st.params[:1, 4:])      # the generator shares them
        rm[shared] = np.stack([f.rmse_deg_ for f in fits])
    print("shared-timing RMSE deg: shared hands", rm[True].mean(axis=(1, 2)).round(3),
          "independent hands", rm[False].mean(axis=(1, 2)).round(3))
    assert rm[True].max() < 0.6                               # within the 0.5 deg noise at every joint
    assert rm[False].mean() > 1.5 * rm[True].mean()


def test_shared_stroke_weights_share_onset_and_duration_and_free_the_shifts():
    D, J, K = 4, 3, 2
    W = shared_timing_weights(D, J, True, n_extra=K)
    p = 6 * J + (2 + J) * K
    k = 2 * J + 4 * D * J + (2 + D * J) * K
    assert W.shape == (D * p, k) and np.all(W.sum(axis=1) == 1)
    np.testing.assert_array_equal(W.reshape(D, p, k)[:, :6 * J, :2 * J + 4 * D * J],
                                  shared_timing_weights(D, J, True).reshape(D, 6 * J, -1))   # N = 1 unchanged
    z = np.random.default_rng(2).normal(size=k)
    x = (W @ z).reshape(D, p)
    st = x[:, 6 * J:].reshape(D, K, 2 + J)
    assert np.all(st[:, :, :2] == st[:1, :, :2])             # onsets and durations shared by the digits
    assert len(np.unique(st[:, :, 2:])) == D * K * J          # every digit's shifts its own
    assert inputs_per_hand(D, J, True, n_strokes=K + 1) == k + 1 + D + 4 * D * J


@pytest.mark.slow
def test_shared_timing_with_a_shared_stroke():
    """Hands whose digits share their timing and one extra stroke's onset and duration (shifts per digit) are
    tracked within the noise by shared timing with two strokes; with one stroke (the fit it starts from)
    they are not."""
    model = load_model()
    chain = ChainParams.from_segments(hand_segments(model, 0.19))
    trials = make_synthetic_trials(1, seed=4, model=model, shared_timing=True, sub_movements=1, noise_deg=0.5,
                                   T_range=(1.0, 1.0))
    kins = [synthetic_kinematics(st, model) for st in trials]
    two = SharedTimingIdentifier(n_strokes=2, model=model).fit_many(kins, [chain])
    for st, f2 in zip(trials, two):
        assert f2.strokes_.shape == (4, 1, 5) and f2.n_inputs_ == 54 + 2 + 12 and f2.result_.success
        assert np.all(f2.strokes_[:, :, :2] == f2.strokes_[:1, :, :2])
        assert f2.rmse_deg_.mean() <= f2.single_stroke_rmse_deg_.mean()
        # the stroke comes back near its generated duration, and its onset within 0.12 s (the hand's detected
        # onset and its fitted activation trade off against the stroke's start)
        assert abs(f2.strokes_[0, 0, 1] - st.strokes[0, 0, 1]) < 0.04
        assert abs(f2.strokes_[0, 0, 0] - st.strokes[0, 0, 0]) < 0.12
    r1 = np.mean([f.single_stroke_rmse_deg_.mean() for f in two]); r2 = np.mean([f.rmse_deg_.mean() for f in two])
    print("shared timing with a shared stroke, RMSE deg: N = 1", round(r1, 3), "N = 2", round(r2, 3))
    assert max(f.rmse_deg_.max() for f in two) < 1.0          # every joint within twice the 0.5 deg noise
    assert r1 > 2 * r2


def test_joint_roles_pair_the_thumb_with_the_fingers_by_homology():
    """The whole hand's thumb (CMC flexion, CMC ab/adduction, MCP, IP) shares its time functions with the
    fingers' (MCP ab/adduction, MCP, PIP, DIP) by role: flexion joints counted from the tip, ab/adduction with
    ab/adduction; the seed's fingers keep their places, so their map is the one of today."""
    seed = load_hand_model(None)
    r, names = joint_roles(seed)
    np.testing.assert_array_equal(r, np.tile(np.arange(3), (4, 1)))
    assert names == ("mcp", "pip", "dip")
    np.testing.assert_array_equal(shared_timing_weights(4, 3, True, 1, r), shared_timing_weights(4, 3, True, 1))
    hand = load_hand_model("whole-hand")
    r, names = joint_roles(hand)
    role = {(c.name, j): int(r[i, k]) for i, c in enumerate(hand.chains) for k, j in enumerate(c.joint_names)}
    for finger in ("index", "middle", "ring", "little"):
        assert role["thumb", "cmc_fe"] == role[finger, "mcp"]
        assert role["thumb", "cmc_aa"] == role[finger, "mcp_aa"]
        assert role["thumb", "mcp"] == role[finger, "pip"]
        assert role["thumb", "ip"] == role[finger, "dip"]
    assert len(set(role.values())) == 4 and names == ("cmc_fe/mcp", "cmc_aa/mcp_aa", "mcp/pip", "ip/dip")
    D, J = 5, 4
    W = shared_timing_weights(D, J, True, roles=r)
    z = np.random.default_rng(3).normal(size=W.shape[1])
    p = (W @ z).reshape(D, 6, J)
    for row in (4, 5):                                       # alpha and beta: equal within a role, else not
        vals = {role[c.name, j]: p[i, row, k] for i, c in enumerate(hand.chains) for k, j in enumerate(c.joint_names)}
        for (c, j), q in role.items():
            i = hand.chain_names.index(c)
            assert p[i, row, hand.chains[i].joint_names.index(j)] == vals[q]
        assert len(set(vals.values())) == 4
    assert len(np.unique(p[:, :4])) == 4 * D * J              # every gain free
    # 8 timing and 80 gains fitted; the shared onset, 5 window ends, 80 recorded start and end states
    assert W.shape[1] == 88 and inputs_per_hand(D, J, roles=r) == 88 + 1 + 5 + 80
    with pytest.raises(InputError, match="roles"):
        shared_timing_weights(D, J, True, roles=r[:4])


def test_joint_roles_refuse_chains_of_different_sizes(tmp_path):
    """Shared timing pairs joints of chains of one size: a model with a three-joint and a four-joint chain is
    refused by name."""
    hand = load_hand_model("whole-hand")
    from dataclasses import replace

    short = replace(hand.chains[1], joints=hand.chains[1].joints[1:], segments=hand.chains[1].segments[1:])
    mixed = replace(hand, chains=(hand.chains[0], short) + tuple(hand.chains[2:]))
    with pytest.raises(InputError, match="one size"):
        joint_roles(mixed)
