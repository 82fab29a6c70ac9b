"""The measured-movement data model: one trial of finger flexion angles over time."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .layout import SEED_LAYOUT, Layout


@dataclass(frozen=True)
class Trial:
    """One recorded movement of digits 2-5.

    Attributes
    ----------
    time : (n,) s, strictly increasing, not necessarily uniform.
    angles : (n, C, J) rad, the model's sign convention (flexion positive in the seed's hand), chain-major
        in ``layout`` order (seed: index..little x MCP, PIP, DIP); NaN where a joint was not recorded.
    present : (C, J) bool, which joints were recorded.
    layout : the chains, joints and columns of the two trailing axes (:mod:`handdyn.core.layout`).
    hand_length_m : hand length (m), wrist crease to middle fingertip.
    hand_breadth_m : hand breadth (m) across the MCP heads, or None.
    subject, movement, side, source, name : metadata (movement e.g. 'grasp', 'enslaving', 'flexion').
    extra : free-form metadata from the sidecar.
    """

    time: np.ndarray
    angles: np.ndarray
    present: np.ndarray
    hand_length_m: float
    hand_breadth_m: float | None = None
    subject: str | None = None
    movement: str | None = None
    side: str | None = None
    source: str | None = None
    name: str = "trial"
    extra: dict = field(default_factory=dict)
    layout: Layout = SEED_LAYOUT

    @property
    def n(self) -> int:
        return int(self.time.shape[0])

    @property
    def digits_complete(self) -> tuple[str, ...]:
        """Chains whose every joint is present (only those are modelled)."""
        return tuple(self.layout.chains[i] for i in self.layout.complete_chains(self.present))

    def angles_deg_table(self) -> dict[str, np.ndarray]:
        """Recorded joints as ``{column: degrees}``."""
        out = {}
        lay = self.layout
        for i, cols in enumerate(lay.columns):
            for k, c in enumerate(cols):
                if self.present[i, k]:
                    out[c] = np.degrees(self.angles[:, i, k]) * lay.sign(i, k)
        return out

    def with_(self, **changes) -> "Trial":
        return replace(self, **changes)

    def metadata(self) -> dict:
        return {
            "name": self.name, "subject": self.subject, "movement": self.movement, "side": self.side,
            "source": self.source, "hand_length_mm": self.hand_length_m * 1e3,
            "hand_breadth_mm": None if self.hand_breadth_m is None else self.hand_breadth_m * 1e3,
            "joints": [c for i, cols in enumerate(self.layout.columns) for k, c in enumerate(cols)
                       if self.present[i, k]],
            "n_samples": self.n, "duration_s": float(self.time[-1] - self.time[0]),
        }
