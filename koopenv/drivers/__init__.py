"""koopenv.drivers: every driver that can sit in the loop.

- :mod:`~koopenv.drivers.human`, :mod:`~koopenv.drivers.road`: the synthetic people of the
  study and the batched view of the road they drive from;
- :mod:`~koopenv.drivers.lifting`, :mod:`~koopenv.drivers.koopman`: the paper's Koopman model
  (polynomial observables, EDMD fit, open-loop rollout);
- :mod:`~koopenv.drivers.rls`: its recursive-least-squares online update (Algorithm 1);
- :mod:`~koopenv.drivers.idm`, :mod:`~koopenv.drivers.lag`: the reference models (IDM, a
  first-order-lag follower of the advisory).
"""

from koopenv.drivers.human import (
    HumanDriver,
    HumanParams,
    sample_population,
    study_population,
)
from koopenv.drivers.idm import IDMDriver, IDMParams, idm_acceleration, stop_line_gap_m
from koopenv.drivers.koopman import KoopmanDriverModel, KoopmanFitWarning
from koopenv.drivers.lag import FirstOrderLagDriver, LagParams
from koopenv.drivers.lifting import PolynomialLifting
from koopenv.drivers.rls import RLSHistory, RLSKoopman
from koopenv.drivers.road import RoadAhead, RoadSensor

IDM = IDMDriver
"""Alias: the intelligent driver model seated as a driver."""

__all__ = [
    "IDM",
    "FirstOrderLagDriver",
    "HumanDriver",
    "HumanParams",
    "IDMDriver",
    "IDMParams",
    "KoopmanDriverModel",
    "KoopmanFitWarning",
    "LagParams",
    "PolynomialLifting",
    "RLSHistory",
    "RoadAhead",
    "RoadSensor",
    "RLSKoopman",
    "idm_acceleration",
    "sample_population",
    "stop_line_gap_m",
    "study_population",
]
