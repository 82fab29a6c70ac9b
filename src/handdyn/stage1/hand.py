"""Stage I on a model's whole hand: one identification per chain group, the results laid on the model's layout.

A model's chains come in :class:`handdyn.model.ChainGroup` s (:meth:`handdyn.model.Model.chain_groups`):
chains with the same joints, stacked.  An identifier fits the chains of one group together (its problem has
one number of joints J, its tables one set of joint names); a hand whose chains differ (fingers of three
joints and a thumb of four) is fitted group by group, and :func:`combine_hand_fits` lays the groups' fits on
the model's layout (C chains x the longest chain's J joints, NaN in the padding) as one
:class:`~handdyn.stage1.identify.HandFit`.  The seed's hand is one group: its fit is the identifier's own.
"""

from __future__ import annotations

import numpy as np

from .identify import HandFit, IdentificationResult, hand_fit_from


def group_digits(groups, digits) -> list[tuple[object, list[int], object]]:
    """For every group with chains among ``digits`` (layout indices): (group, those chains, their dynamics
    stacked in that order; :meth:`handdyn.model.ChainGroup.take`)."""
    out = []
    for g in groups:
        idx, chain = g.take(digits)
        if idx:
            out.append((g, idx, chain))
    return out


def fit_model_hand(kin, groups, digits, make_identifier) -> list[tuple[object, object]]:
    """Fit the chains ``digits`` of kinematics ``kin`` (laid out as the model: ``kin.layout``), one identifier
    per chain group: ``make_identifier()`` returns a fresh estimator (:class:`ActuatorIdentifier` or a
    subclass).  Returns [(group, fitted identifier)] in the groups' order."""
    return [(g, make_identifier().fit(kin, chain, digits=idx)) for g, idx, chain in group_digits(groups, digits)]


def fit_model_hands(kins, groups, digits, make_identifier, fit_batch) -> list[list[tuple[object, object]]]:
    """Fit several trials' hands as batches, one batch per chain group across the trials (chains of one size
    and joint names share one compiled problem): ``kins``, ``groups`` (each trial's
    :meth:`handdyn.model.Model.chain_groups`, the same model so the same groups in the same order) and
    ``digits`` (each trial's layout indices to fit) are per trial; ``make_identifier()`` returns a fresh
    estimator and ``fit_batch(identifiers, kins, chains, digit_lists)`` fits them as one batch
    (:func:`handdyn.stage1.identify.fit_group`, :func:`handdyn.stage1.strokes.fit_strokes_group`).  Returns
    per trial [(group, fitted identifier)] in the groups' order (a group none of whose chains the trial
    fits is absent)."""
    fits: list[list[tuple[object, object]]] = [[] for _ in kins]
    for gi in range(len(groups[0]) if groups else 0):
        members = [(k, *groups[k][gi].take(digits[k])) for k in range(len(kins))]
        members = [m for m in members if m[1]]
        if not members:
            continue
        idents = [make_identifier() for _ in members]
        fit_batch(idents, [kins[k] for k, _, _ in members], [ch for _, _, ch in members],
                  [idx for _, idx, _ in members])
        for (k, _, _), idf in zip(members, idents):
            fits[k].append((groups[k][gi], idf))
    return fits


def combine_hand_fits(fits, kin) -> HandFit:
    """One :class:`HandFit` on the layout of ``kin`` from the :class:`HandFit` s of identifiers fitted group
    by group (``fits``: [(group, HandFit)]): arrays (n, C, J) with J the longest chain's joints (NaN for the
    chains not fitted and the padding), ``params_`` (C, 6, J), the result's digits in layout order, its wall
    time the sum and its success every group's.  A single fit covering the whole layout is returned as is."""
    lay = kin.layout
    C, J = lay.shape
    if len(fits) == 1 and fits[0][1].params_.shape == (C, 6, J):
        return fits[0][1]
    n = np.asarray(kin.time).size
    arrays = {k: np.full((n, C, J), np.nan) for k in ("theta_sim_", "tau_", "tau_flex_", "tau_ext_", "tau_star_")}
    rmse, nmse = np.full((C, J), np.nan), np.full((C, J), np.nan)
    params = np.full((C, 6, J), np.nan)
    onset = np.zeros(C, int)
    digits, wall, methods = {}, 0.0, []
    for g, hf in fits:
        idx, Jg = list(g.index), g.n_joints
        for k, a in arrays.items():
            a[:, idx, :Jg] = np.asarray(getattr(hf, k))[:, idx]
        rmse[idx, :Jg], nmse[idx, :Jg] = hf.rmse_deg_[idx], hf.torque_nmse_[idx]
        params[idx, :, :Jg] = hf.params_[idx]
        onset[idx] = hf.onset_index_[idx]
        digits.update(hf.result_.digits)
        wall += hf.result_.wall_time_s
        methods.append(hf.result_.method)
    ordered = {c: digits[c] for c in lay.chains if c in digits}
    success = all(f.success for f in ordered.values())
    result = IdentificationResult(ordered, methods[0] if methods else "", wall, success,
                                  "all digits within the torque tolerance" if success else
                                  "some digits exceed the torque tolerance: " +
                                  ", ".join(d for d, f in ordered.items() if not f.success))
    return HandFit(np.asarray(kin.time), np.asarray(kin.theta), arrays["theta_sim_"], arrays["tau_"],
                   arrays["tau_flex_"], arrays["tau_ext_"], arrays["tau_star_"], rmse, nmse, params, onset, result)


def hand_fit(kin, fits) -> HandFit:
    """:func:`combine_hand_fits` of fitted identifiers ([(group, identifier)], :func:`fit_model_hand`)."""
    return combine_hand_fits([(g, hand_fit_from(idf, kin)) for g, idf in fits], kin)
