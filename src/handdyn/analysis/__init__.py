"""Analyses on top of Stages I and II: the invariants of Ch. III (:mod:`.invariants`, figures in
:mod:`.figures`, the per-trial study tables and results store in :mod:`.study`)."""

from .invariants import (TENDONS, CrossDigitCorrelation, KneeResult, PCAResult, angle_features, anova,
                         cross_digit_correlation, force_features, knee_of_residual_variance, pca,
                         trial_invariants)

__all__ = ["TENDONS", "CrossDigitCorrelation", "KneeResult", "PCAResult", "angle_features", "anova",
           "cross_digit_correlation", "force_features", "knee_of_residual_variance", "pca", "trial_invariants"]
