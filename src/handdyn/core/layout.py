"""The layout of a hand's joints in arrays and trial files: which chains, which joints, which columns.

Every per-joint array of handdyn has the trailing axes (chain, joint): a trial's angles are (n, C, J), its
``present`` mask (C, J).  A :class:`Layout` says what those axes hold: the chains in order, each chain's
joint names and the trial column (and sign) of each joint.  Chains may have different numbers of joints;
the joint axis is then padded to the longest chain and :attr:`Layout.exists` marks the real slots (a padded
slot is never present).

The layout is the part of a model (:class:`handdyn.model.Model`, ``Model.layout``) that reading and
smoothing a trial need; it lives here, below the model, so that the input layer does not depend on the
dynamics.  :data:`SEED_LAYOUT` is the seed's hand (digits 2-5 x MCP, PIP, DIP, columns ``<digit>_<joint>``),
the default everywhere a layout is not given.

A layout may also name columns that a trial file holds but the model does not model (``unmodelled``: read,
accepted, not used, e.g. a glove's palm-arch and wrist channels) and the plausibility range of each joint's
model angle (``ranges_deg``; None: the reader's fixed default, :data:`handdyn.core.io.ANGLE_RANGE_DEG`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Layout:
    """Chains (C names), their joints (names per chain) and each joint's trial column and sign (+1/-1:
    model angle = sign x column angle).

    ``unmodelled``: trial columns that are read but not modelled (accepted in a trial file, not used).
    ``ranges_deg``: per chain and joint the plausibility range (lower, upper) of the model angle in degrees,
    or None (every joint: the reader's default range)."""

    chains: tuple[str, ...]
    joints: tuple[tuple[str, ...], ...]
    columns: tuple[tuple[str, ...], ...]
    signs: tuple[tuple[int, ...], ...] | None = None
    # not part of the hand's structure: a layout equals the seed's (SEED_LAYOUT) whatever they hold
    unmodelled: tuple[str, ...] = field(default=(), compare=False)
    ranges_deg: tuple[tuple[tuple[float, float], ...], ...] | None = field(default=None, compare=False)

    def __post_init__(self):
        if len(self.joints) != len(self.chains) or len(self.columns) != len(self.chains):
            raise ValueError("a layout needs joints and columns for every chain")
        for c, j, col in zip(self.chains, self.joints, self.columns):
            if len(j) != len(col) or not j:
                raise ValueError(f"chain {c!r}: {len(j)} joints but {len(col)} columns")
        flat = [c for cols in self.columns for c in cols]
        if len(set(flat)) != len(flat):
            raise ValueError("a trial column is read by two joints")
        if self.signs is not None and [len(s) for s in self.signs] != [len(j) for j in self.joints]:
            raise ValueError("a layout needs one sign per joint")
        if self.ranges_deg is not None and [len(r) for r in self.ranges_deg] != [len(j) for j in self.joints]:
            raise ValueError("a layout needs one range per joint")
        if len(set(self.unmodelled)) != len(self.unmodelled):
            raise ValueError("an unmodelled column is named twice")
        both = sorted(set(self.unmodelled) & (set(flat) | {"time"}))
        if both:
            raise ValueError(f"column {both[0]!r} is both read by a joint (or the time) and unmodelled")

    @property
    def n_chains(self) -> int:
        return len(self.chains)

    @property
    def max_joints(self) -> int:
        return max(len(j) for j in self.joints)

    @property
    def shape(self) -> tuple[int, int]:
        """(C, J): the trailing axes of every per-joint array."""
        return (self.n_chains, self.max_joints)

    @property
    def exists(self) -> np.ndarray:
        """(C, J) bool: the slots that are joints (False only for the padding of shorter chains)."""
        out = np.zeros(self.shape, bool)
        for i, j in enumerate(self.joints):
            out[i, : len(j)] = True
        return out

    @property
    def all_columns(self) -> tuple[str, ...]:
        """Every joint's trial column, chain-major."""
        return tuple(c for cols in self.columns for c in cols)

    def slot(self, column: str) -> tuple[int, int]:
        """(chain, joint) index of a trial column."""
        for i, cols in enumerate(self.columns):
            if column in cols:
                return i, cols.index(column)
        raise KeyError(column)

    def label(self, i: int, k: int) -> str:
        """``<chain>_<joint>``: how outputs (torque and angle tables, figures) name joint ``k`` of chain ``i``
        (the seed's trial columns are the same names)."""
        return f"{self.chains[i]}_{self.joints[i][k]}"

    def sign(self, i: int, k: int) -> int:
        return 1 if self.signs is None else int(self.signs[i][k])

    def column_range_deg(self, column: str) -> tuple[float, float] | None:
        """The plausibility range (lower, upper) of a joint column *as recorded* (deg; the model angle's range
        with the joint's sign undone), or None when the layout has no ranges (the reader's default applies)."""
        if self.ranges_deg is None:
            return None
        i, k = self.slot(column)
        lo, hi = self.ranges_deg[i][k]
        return (lo, hi) if self.sign(i, k) == 1 else (-hi, -lo)

    def missing_columns(self, present: np.ndarray) -> list[tuple[int, int]]:
        """(chain, joint) of every joint that ``present`` (C, J) lacks, chain-major."""
        return [(i, k) for i, js in enumerate(self.joints) for k in range(len(js)) if not present[i, k]]

    def complete_chains(self, present: np.ndarray) -> list[int]:
        """Indices of the chains whose every joint is present in ``present`` (C, J)."""
        ex = self.exists
        return [i for i in range(self.n_chains) if bool(np.all(present[i][ex[i]]))]


SEED_LAYOUT = Layout(
    chains=("index", "middle", "ring", "little"),
    joints=(("mcp", "pip", "dip"),) * 4,
    columns=tuple(tuple(f"{d}_{j}" for j in ("mcp", "pip", "dip")) for d in ("index", "middle", "ring", "little")),
)
