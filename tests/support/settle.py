"""How far from its goal the simulated arm may be when it is first reported at rest: the model
(mk2spec.model) calls a joint moving above MOVING_RAD_S, and its drive closes the last of the
error critically damped at the natural frequency wn, where the error trails the speed by about
1/wn; so at the first tick reported at rest the error is up to MOVING_RAD_S / wn (3.5 counts on
joint 2, whose counts are the finest), plus a count of quantisation. It settles on from there
(the in-position flag comes at 1 count), but the run's final error is read at that first tick."""

from __future__ import annotations

import numpy as np

from mk2spec.model import MOVING_RAD_S, SimParams
from mk2spec.robot import default_profile


def rest_residual_counts(profile=None, params: SimParams = SimParams()) -> np.ndarray:
    """Per joint: the greatest final error, in counts, of an arm just reported at rest."""
    profile = profile or default_profile()
    return np.ceil(MOVING_RAD_S / params.natural_frequency_rad_s / profile.rad_per_count) + 1


def settled(final_error_counts, profile=None) -> bool:
    """A run's final error (counts per joint) within what an arm just at rest may show."""
    err = np.asarray(final_error_counts)
    return err.size > 0 and bool(np.all(err <= rest_residual_counts(profile)))
