"""koopenv.drivers: every driver that can sit in the loop.

- :mod:`~koopenv.drivers.lifting`, :mod:`~koopenv.drivers.koopman`: the paper's Koopman model
  (polynomial observables, EDMD fit, open-loop rollout);
- :mod:`~koopenv.drivers.rls`: its recursive-least-squares online update (Algorithm 1);
- :mod:`~koopenv.drivers.idm`, :mod:`~koopenv.drivers.lag`: the reference models (IDM, a
  first-order-lag follower of the advisory).
"""

from koopenv.drivers.idm import IDMDriver, IDMParams, idm_acceleration, stop_line_gap_m
from koopenv.drivers.koopman import KoopmanDriverModel, KoopmanFitWarning
from koopenv.drivers.lag import FirstOrderLagDriver, LagParams
from koopenv.drivers.lifting import PolynomialLifting
from koopenv.drivers.rls import RLSHistory, RLSKoopman

IDM = IDMDriver
"""Alias: the intelligent driver model seated as a driver."""

__all__ = [
    "IDM",
    "FirstOrderLagDriver",
    "IDMDriver",
    "IDMParams",
    "KoopmanDriverModel",
    "KoopmanFitWarning",
    "LagParams",
    "PolynomialLifting",
    "RLSHistory",
    "RLSKoopman",
    "idm_acceleration",
    "stop_line_gap_m",
]
