"""Parameter identification: a continuous-discrete EKF (filterpy) estimates
inertia J and viscous friction B_v (and optionally Coulomb friction F_c) of
one gimbal axis from live data (paper §3, eq 11–15), with consistency tests
of its innovations and an honest account of its uncertainty.

- :mod:`identification.model`: the models (the paper's lag of eq 12, the
  Padé factor of eq 11, the delay itself; the optional Coulomb term) and the
  coordinates of the parameters;
- :mod:`identification.discretization`: the exact discretization of the
  linearized model over a sample, in closed form;
- :mod:`identification.ekf`: the filter, one sample at a time;
- :mod:`identification.consistency`: NIS and whiteness tests, the
  model-adequacy verdict;
- :mod:`identification.online`: the stream a live session feeds and polls,
  convergence, the result; :func:`identify_axis` on a log.

Pure math: no I/O, no threads, no clocks.
"""

from identification.consistency import (
    Adequacy,
    ConsistencyReport,
    ConsistencySettings,
    innovation_consistency,
)
from identification.ekf import Discretization, EkfTuning, MeasurementUpdate, ParameterEKF
from identification.errors import FilterDivergedError, IdentificationError
from identification.model import AxisModel, DelayModel, ModelStructure, Parameterization
from identification.online import (
    ConvergenceCriterion,
    IdentificationResult,
    LiveEstimate,
    OnlineIdentifier,
    ParameterEstimate,
    identify_axis,
)

__all__ = [
    "Adequacy",
    "AxisModel",
    "ConsistencyReport",
    "ConsistencySettings",
    "ConvergenceCriterion",
    "DelayModel",
    "Discretization",
    "EkfTuning",
    "FilterDivergedError",
    "IdentificationError",
    "IdentificationResult",
    "LiveEstimate",
    "MeasurementUpdate",
    "ModelStructure",
    "OnlineIdentifier",
    "ParameterEKF",
    "ParameterEstimate",
    "Parameterization",
    "identify_axis",
    "innovation_consistency",
]
