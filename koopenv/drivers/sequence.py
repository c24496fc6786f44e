r"""A recurrent (GRU) sequence model of the driver: the deep-learning baseline the paper argues
against.

The paper motivates Koopman + RLS by saying that machine-learning driver models "require
extensive offline training with large datasets and significant computational resources" and
adapt poorly online. This module is the model that claim is measured against
(``scripts/sequence_baseline.py``): a small GRU over the *same* state and input as
:class:`koopenv.drivers.koopman.KoopmanDriverModel`.

Model
-----
State ``x_k = [v_k, F_tr,k]`` (speed [m/s], net tractive force [N]), input ``u`` the advisory
speed [m/s], read ``p = round(preview_s / dt)`` samples ahead exactly as the Koopman model does
(:func:`koopenv.drivers.koopman.preview_input`; ``preview_s = 0`` is the paper's input). In the
Koopman model's scaled units (``x~ = [v / s_v, F / s_F]``, ``u~ = u / s_v``,
:data:`~koopenv.drivers.lifting.DEFAULT_SPEED_SCALE_MPS`,
:data:`~koopenv.drivers.lifting.DEFAULT_FORCE_SCALE_N`):

.. math::

    h_0 = \tanh(W_0 \tilde x_0 + b_0), \qquad
    h_{k+1} = \mathrm{GRU}(h_k, [\tilde x_k, \tilde u_{k+p}]), \qquad
    \tilde x_{k+1} = \tilde x_k + \sigma \odot (W_o h_{k+1} + b_o),

one GRU layer of :attr:`SequenceSettings.hidden` units (``torch.nn.GRUCell``'s equations),
``sigma`` the per-state standard deviation of the one-step increments of the training data
(``delta_scale_``). The initial hidden state comes from the measured start state alone, so a
run re-initialised from a measurement (the paper's horizons) needs no history. An open-loop
run (:meth:`SequenceDriverModel.simulate`) feeds its own ``x_{k+1}`` back;
:meth:`~SequenceDriverModel.predict_one_step` feeds the *measured* ``x_k`` (the hidden state
then carries the measured history) and returns each ``x_{k+1}``.

Training (:meth:`SequenceDriverModel.fit`)
------------------------------------------
Simulation-error training: the trajectories are cut into windows of
:attr:`~SequenceSettings.window_s` (the first window's offset drawn anew every epoch from the
seeded generator), each run open loop from its measured first state with its own predictions
fed back, loss ``mean((v^ - v)^2 / s_v^2 + (F^ - F)^2 / s_F^2)``; Adam, gradient norm clipped.
After every epoch the model is scored on the validation data with the score the Koopman
look-ahead search uses: open-loop runs re-initialised every
:attr:`~SequenceSettings.val_horizon_s`, ``RMSE(v) / s_v + RMSE(F) / s_F``. The best epoch's
weights are kept; training stops after :attr:`~SequenceSettings.patience` epochs without an
improvement (early stopping) or at :attr:`~SequenceSettings.max_epochs`.

Determinism: the weights are initialised and the windows drawn from ``seed`` alone (a private
torch generator and a numpy Generator; the global RNG is left alone) and the fit runs with
``torch.use_deterministic_algorithms``; on the CPU two fits with the same data and settings
give the same weights bit for bit. The network trains in float32 on ``device`` (``"auto"``:
CUDA when present, else CPU); prediction, the seat and the saved file use the weights as
float64 numpy arrays on the CPU.

Files are ``.npz`` with JSON metadata and a format version (no pickle), like the Koopman
model's.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from koopenv.atomic import write_atomic
from koopenv.drivers.koopman import horizon_windows, preview_input
from koopenv.drivers.lifting import DEFAULT_FORCE_SCALE_N, DEFAULT_SPEED_SCALE_MPS
from koopenv.fileio import read_model_npz

__all__ = ["SequenceSettings", "SequenceDriverModel", "GradientAdapter", "AdaptSettings",
           "SequenceSeatDriver", "FORMAT_NAME", "FORMAT_VERSION", "resolve_device"]

FORMAT_NAME = "koopenv.SequenceDriverModel"
"""Name written into saved model files."""
FORMAT_VERSION = 1
"""Version of the saved-model format; :meth:`SequenceDriverModel.load` accepts only this one."""

N_STATE = 2
"""State dimension ``[v, F_tr]``."""
N_INPUT = N_STATE + 1
"""GRU input dimension: the state and the (looked-ahead) advisory."""

_WEIGHTS = ("init_w", "init_b", "w_ih", "w_hh", "b_ih", "b_hh", "out_w", "out_b")
"""The network's arrays, in the saved file and in ``weights_``."""


@dataclass(frozen=True)
class SequenceSettings:
    """Architecture and training settings of :class:`SequenceDriverModel` (module docstring)."""

    hidden: int = 32
    """GRU hidden units (one layer)."""
    preview_s: float = 0.0
    """Input look-ahead [s] (0: the paper's current advisory)."""
    window_s: float = 10.0
    """Length of the open-loop training windows [s]."""
    batch_size: int = 32
    """Windows per gradient step."""
    learning_rate: float = 3e-3
    """Adam step size."""
    max_epochs: int = 30
    """Most passes over the training windows."""
    patience: int = 4
    """Epochs without a validation improvement before training stops."""
    min_improvement: float = 1e-3
    """Relative decrease of the validation score that counts as an improvement [-]."""
    grad_clip: float = 1.0
    """Largest gradient norm (clipped above)."""
    val_horizon_s: float = 20.0
    """Re-initialisation period of the validation runs [s] (the Koopman look-ahead search's
    ``auto_horizon_s``)."""
    validation_fraction: float = 0.2
    """Share of every trajectory's end held out when :meth:`SequenceDriverModel.fit` gets no
    validation data."""
    seed: int = 0
    """Seed of the weight initialisation and of the windows' offsets."""
    dt: float = 0.025
    """Sample time [s] (the study's 40 Hz)."""
    speed_scale: float = DEFAULT_SPEED_SCALE_MPS
    """``s_v`` [m/s] of the scaled units (the Koopman model's)."""
    force_scale: float = DEFAULT_FORCE_SCALE_N
    """``s_F`` [N] of the scaled units (the Koopman model's)."""

    def __post_init__(self) -> None:
        ints = {"hidden": 1, "batch_size": 1, "max_epochs": 1, "patience": 1}
        for name, low in ints.items():
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or isinstance(v, bool) or v < low:
                raise ValueError(f"SequenceSettings.{name} must be an integer >= {low}, got {v!r}")
        for name in ("window_s", "learning_rate", "grad_clip", "val_horizon_s", "dt",
                     "speed_scale", "force_scale"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
                raise ValueError(f"SequenceSettings.{name} must be a positive number, got {v!r}")
        if not (np.isfinite(self.preview_s) and self.preview_s >= 0):
            raise ValueError(f"SequenceSettings.preview_s must be seconds >= 0, got "
                             f"{self.preview_s!r}")
        if not 0 < self.validation_fraction < 1:
            raise ValueError("SequenceSettings.validation_fraction must be in (0, 1), got "
                             f"{self.validation_fraction!r}")
        if not 0 <= self.min_improvement < 1:
            raise ValueError("SequenceSettings.min_improvement must be in [0, 1), got "
                             f"{self.min_improvement!r}")

    @property
    def preview_steps(self) -> int:
        """Look-ahead in samples."""
        return int(round(self.preview_s / self.dt))

    @property
    def window_steps(self) -> int:
        """Training window in samples (at least 2)."""
        return max(2, int(round(self.window_s / self.dt)))


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """``"auto"``: CUDA when present, else CPU; anything else as ``torch.device`` reads it."""
    if isinstance(device, str) and device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


# ---------------------------------------------------------------------------- input handling
def _as_trajectories(x, u, what: str = "") -> tuple[list[np.ndarray], list[np.ndarray]]:
    """One trajectory or lists of them, checked, as lists of float arrays."""
    label = f"{what}: " if what else ""
    if isinstance(x, np.ndarray) or not isinstance(x, Sequence):
        xs, us = [x], [u]
    else:
        xs = list(x)
        us = list(u) if isinstance(u, Sequence) else None
        if us is None or len(xs) != len(us):
            raise ValueError(f"{label}x and u must both be arrays or lists of the same length")
    if not xs:
        raise ValueError(f"{label}no trajectories given")
    out_x, out_u = [], []
    for i, (xi, ui) in enumerate(zip(xs, us, strict=True)):
        xi = np.asarray(xi, dtype=float)
        ui = np.asarray(ui, dtype=float)
        if xi.ndim != 2 or xi.shape[1] != N_STATE:
            raise ValueError(f"{label}trajectory {i}: x must have shape (T, 2) [v, F_tr], got "
                             f"{xi.shape}")
        if ui.ndim == 2 and ui.shape[1] == 1:
            ui = ui[:, 0]
        if ui.shape != (len(xi),):
            raise ValueError(f"{label}trajectory {i}: u must have shape ({len(xi)},), got "
                             f"{ui.shape}")
        if len(xi) < 2:
            raise ValueError(f"{label}trajectory {i}: needs at least 2 samples, got {len(xi)}")
        if not (np.all(np.isfinite(xi)) and np.all(np.isfinite(ui))):
            raise ValueError(f"{label}trajectory {i}: x and u must be finite (found NaN or inf)")
        out_x.append(xi)
        out_u.append(ui)
    return out_x, out_u


def _tail_split(xs, us, fraction: float):
    """The last ``fraction`` of every trajectory held out (pieces of >= 2 samples)."""
    fit_x, fit_u, val_x, val_u = [], [], [], []
    for x, u in zip(xs, us, strict=True):
        cut = int(round(len(x) * (1 - fraction)))
        if cut >= 2:
            fit_x.append(x[:cut])
            fit_u.append(u[:cut])
        if len(x) - cut >= 2:
            val_x.append(x[cut:])
            val_u.append(u[cut:])
    if not fit_x or not val_x:
        raise ValueError("trajectories too short to hold out validation data")
    return fit_x, fit_u, val_x, val_u


# ---------------------------------------------------------------------------- the network
class _Net(torch.nn.Module):
    """Initial-state encoder, one GRU cell, increment head (module docstring)."""

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.init = torch.nn.Linear(N_STATE, hidden)
        self.cell = torch.nn.GRUCell(N_INPUT, hidden)
        self.out = torch.nn.Linear(hidden, N_STATE)
        with torch.no_grad():  # start as "nothing changes": the increments grow from zero
            self.out.weight.mul_(0.1)
            self.out.bias.zero_()

    def rollout(self, x0: torch.Tensor, u: torch.Tensor, sigma: torch.Tensor,
                x_meas: torch.Tensor | None = None) -> torch.Tensor:
        """``x0`` (n, 2), ``u`` (n, H) scaled -> (n, H + 1, 2) scaled; with ``x_meas`` (n, H, 2)
        the measured states are fed instead of the predictions (one-step mode)."""
        h = torch.tanh(self.init(x0))
        x = x0
        out = [x0]
        for k in range(u.shape[1]):
            x_in = x if x_meas is None else x_meas[:, k]
            h = self.cell(torch.cat([x_in, u[:, k:k + 1]], dim=1), h)
            x = x_in + sigma * self.out(h)
            out.append(x)
        return torch.stack(out, dim=1)


def _weights_of(net: _Net) -> dict[str, np.ndarray]:
    return {"init_w": net.init.weight, "init_b": net.init.bias,
            "w_ih": net.cell.weight_ih, "w_hh": net.cell.weight_hh,
            "b_ih": net.cell.bias_ih, "b_hh": net.cell.bias_hh,
            "out_w": net.out.weight, "out_b": net.out.bias}


def _export(net: _Net) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().double().numpy().copy() for k, v in _weights_of(net).items()}


def _load_into(net: _Net, weights: dict[str, np.ndarray]) -> None:
    with torch.no_grad():
        for k, p in _weights_of(net).items():
            p.copy_(torch.as_tensor(weights[k], dtype=p.dtype, device=p.device))


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def _affine(a: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ w.T + b`` row by row: ``einsum`` (no BLAS) sums each row in the same order
    whatever the number of rows, where a BLAS product rounds a row differently in a batch; so
    a vector env's rows equal single envs bit for bit."""
    return np.einsum("nj,ij->ni", a, w) + b


def _gru_np(w: dict[str, np.ndarray], h: np.ndarray, z: np.ndarray) -> np.ndarray:
    """One ``torch.nn.GRUCell`` step in numpy: ``h`` (n, H), ``z`` (n, 3) -> (n, H)."""
    n_h = h.shape[1]
    gi = _affine(z, w["w_ih"], w["b_ih"])
    gh = _affine(h, w["w_hh"], w["b_hh"])
    r = _sigmoid(gi[:, :n_h] + gh[:, :n_h])
    zz = _sigmoid(gi[:, n_h:2 * n_h] + gh[:, n_h:2 * n_h])
    nn_ = np.tanh(gi[:, 2 * n_h:] + r * gh[:, 2 * n_h:])
    return (1.0 - zz) * nn_ + zz * h


def _rollout_np(w: dict[str, np.ndarray], sigma: np.ndarray, x0: np.ndarray, u: np.ndarray,
                x_meas: np.ndarray | None = None) -> np.ndarray:
    """:meth:`_Net.rollout` in float64 numpy (scaled units)."""
    n, steps = u.shape
    out = np.empty((n, steps + 1, N_STATE))
    out[:, 0] = x0
    h = np.tanh(_affine(x0, w["init_w"], w["init_b"]))
    x = x0
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(steps):
            x_in = x if x_meas is None else x_meas[:, k]
            h = _gru_np(w, h, np.column_stack([x_in, u[:, k]]))
            x = x_in + sigma * _affine(h, w["out_w"], w["out_b"])
            out[:, k + 1] = x
    return out


@contextlib.contextmanager
def _deterministic():
    """``torch.use_deterministic_algorithms(True)`` for the block, the previous mode after."""
    before = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before, warn_only=warn_only)


# ---------------------------------------------------------------------------- windows
@dataclass(frozen=True)
class _Windows:
    """Training windows of equal length, padded, in scaled units."""

    x: np.ndarray
    """(n, W, 2) states."""
    u: np.ndarray
    """(n, W - 1) model inputs (look-ahead applied within the trajectory)."""
    mask: np.ndarray
    """(n, W) True where the sample is data (False: padding past a trajectory's end)."""


def _windows(xs, us, steps: int, preview: int, offsets: Sequence[int], sv: float,
             sf: float) -> _Windows:
    """Windows of ``steps`` samples tiling every trajectory from its offset; a window's last
    sample is the next one's first (no transition is lost)."""
    scale = np.array([sv, sf])
    wx, wu, wm = [], [], []
    for x, u, off in zip(xs, us, offsets, strict=True):
        t = len(x)
        u_in = preview_input(u, preview) / sv
        bounds = [(s0, min(s0 + steps, t)) for s0 in range(off, t - 1, steps - 1)]
        if off > 0:
            bounds.insert(0, (0, min(off + 1, t)))
        for s0, s1 in bounds:
            n = s1 - s0
            if n < 2:
                continue
            xw = np.empty((steps, N_STATE))
            xw[:n] = x[s0:s1] / scale
            xw[n:] = xw[n - 1]
            uw = np.empty(steps - 1)
            uw[:n - 1] = u_in[s0:s1 - 1]
            uw[n - 1:] = uw[n - 2]
            m = np.zeros(steps, dtype=bool)
            m[:n] = True
            wx.append(xw)
            wu.append(uw)
            wm.append(m)
    return _Windows(np.array(wx), np.array(wu), np.array(wm))


class SequenceDriverModel:
    """GRU model of a driver following a speed advisory (see the module docstring).

    Estimator contract: the constructor takes the hyper-parameters (a
    :class:`SequenceSettings` and the device), :meth:`fit` returns ``self``, fitted attributes
    end in ``_``.

    :param settings: architecture and training settings
    :param device: where :meth:`fit` trains: ``"auto"`` (CUDA when present, else CPU),
        ``"cpu"``, ``"cuda"``, ...

    Fitted attributes: ``weights_`` (dict of float64 arrays: ``init_w`` (H, 2), ``init_b``,
    ``w_ih`` (3H, 3), ``w_hh`` (3H, H), ``b_ih``, ``b_hh``, ``out_w`` (2, H), ``out_b``);
    ``delta_scale_`` (2,) scaled increment std; ``preview_steps_``, ``preview_s_``;
    ``history_`` (per epoch: ``epoch``, ``train_loss`` (None for epoch 0, the initial
    weights), ``val_score``, ``seconds`` since the fit began);
    ``best_epoch_``, ``best_score_``, ``n_epochs_``, ``stopped_early_``; ``n_parameters_``,
    ``n_bytes_`` (float32 weights); ``n_samples_`` (training transitions),
    ``n_trajectories_``; ``fit_time_s_``; ``device_`` (where it trained).
    """

    def __init__(self, settings: SequenceSettings = SequenceSettings(), *,
                 device: str = "auto") -> None:
        if not isinstance(settings, SequenceSettings):
            raise TypeError(f"settings must be a SequenceSettings, got {type(settings).__name__}")
        self.settings = settings
        self.device = device

    def get_params(self) -> dict:
        """Constructor arguments, so that ``SequenceDriverModel(**m.get_params())`` clones."""
        return {"settings": self.settings, "device": self.device}

    def __repr__(self) -> str:
        fitted = f", best_epoch_={self.best_epoch_}" if self.is_fitted else ""
        return f"SequenceDriverModel({self.settings!r}, device={self.device!r}{fitted})"

    @property
    def is_fitted(self) -> bool:
        """Whether weights are set (by :meth:`fit` or :meth:`load`)."""
        return hasattr(self, "weights_")

    @property
    def dt(self) -> float:
        """Sample time [s]."""
        return self.settings.dt

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise RuntimeError("SequenceDriverModel is not fitted; call fit() or load() first")

    @property
    def _scale(self) -> np.ndarray:
        return np.array([self.settings.speed_scale, self.settings.force_scale])

    # ------------------------------------------------------------------ fitting
    def fit(self, x, u, *, validation: tuple | None = None,
            init_from: SequenceDriverModel | None = None,
            progress: Callable[[dict], Any] | None = None) -> SequenceDriverModel:
        """Train the network by simulation error with early stopping (module docstring).

        :param x: states ``(T, 2)`` [v m/s, F_tr N], or a list of them, one per trajectory.
        :param u: advisory speeds ``(T,)`` [m/s] aligned with ``x``, or a list of them.
        :param validation: ``(x_val, u_val)`` (same forms) scored after every epoch for early
            stopping; without it the last ``validation_fraction`` of every trajectory is held
            out (and not trained on).
        :param init_from: a fitted model with the same ``hidden`` whose weights and increment
            scale the training starts from (fine-tuning, e.g. a population model to a person);
            None: fresh weights from ``seed``.
        :param progress: called after every epoch with that epoch's ``history_`` entry.
        :return: ``self``.
        :raises ValueError: on data of the wrong shape, non-finite data, or too little of it.
        """
        st = self.settings
        t0 = time.perf_counter()
        xs, us = _as_trajectories(x, u, "fit")
        if validation is not None:
            if not (isinstance(validation, tuple | list) and len(validation) == 2):
                raise ValueError("validation must be a pair (x_val, u_val)")
            val_x, val_u = _as_trajectories(*validation, "validation")
        else:
            xs, us, val_x, val_u = _tail_split(xs, us, st.validation_fraction)
        if init_from is not None:
            init_from._require_fitted()
            if init_from.settings.hidden != st.hidden:
                raise ValueError(f"init_from has {init_from.settings.hidden} hidden units, "
                                 f"these settings {st.hidden}")
        device = resolve_device(self.device)
        steps, p = st.window_steps, st.preview_steps
        sv, sf = st.speed_scale, st.force_scale
        rng = np.random.default_rng(st.seed)
        if init_from is None:
            dx = np.concatenate([np.diff(xi, axis=0) for xi in xs]) / self._scale
            sigma = np.std(dx, axis=0)
            sigma = np.where(sigma > 0, sigma, 1.0)
        else:
            sigma = np.asarray(init_from.delta_scale_, dtype=float)
        gen = torch.Generator().manual_seed(int(st.seed))
        with _deterministic():
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(int(st.seed))
                net = _Net(st.hidden)
            if init_from is not None:
                _load_into(net, init_from.weights_)
            net = net.to(device)
            sig_t = torch.as_tensor(sigma, dtype=torch.float32, device=device)
            opt = torch.optim.Adam(net.parameters(), lr=st.learning_rate)
            w_loss = torch.ones(2, dtype=torch.float32, device=device)
            self._set_weights(_export(net), sigma, p)
            best = self._score(val_x, val_u)
            best_w, best_epoch = self.weights_, 0
            history = [{"epoch": 0, "train_loss": None, "val_score": best,
                        "seconds": time.perf_counter() - t0}]
            stale = 0
            stopped = False
            for epoch in range(1, st.max_epochs + 1):
                offsets = [int(rng.integers(0, max(1, min(steps - 1, len(xi) - 1))))
                           for xi in xs]
                win = _windows(xs, us, steps, p, offsets, sv, sf)
                order = torch.randperm(len(win.x), generator=gen).numpy()
                wx = torch.as_tensor(win.x, dtype=torch.float32, device=device)
                wu = torch.as_tensor(win.u, dtype=torch.float32, device=device)
                wm = torch.as_tensor(win.mask, dtype=torch.float32, device=device)
                net.train()
                total, count = 0.0, 0.0
                for b0 in range(0, len(order), st.batch_size):
                    idx = torch.as_tensor(order[b0:b0 + st.batch_size], device=device)
                    xb, ub, mb = wx[idx], wu[idx], wm[idx]
                    pred = net.rollout(xb[:, 0], ub, sig_t)
                    err = ((pred - xb) ** 2 * w_loss).sum(-1) * mb
                    m = mb[:, 1:].sum()
                    loss = err[:, 1:].sum() / m
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(net.parameters(), st.grad_clip)
                    opt.step()
                    total += float(loss.detach()) * float(m)
                    count += float(m)
                self._set_weights(_export(net), sigma, p)
                score = self._score(val_x, val_u)
                entry = {"epoch": epoch, "train_loss": total / max(count, 1.0),
                         "val_score": score, "seconds": time.perf_counter() - t0}
                history.append(entry)
                if progress is not None:
                    progress(entry)
                if score < best * (1.0 - st.min_improvement):
                    best, best_w, best_epoch, stale = score, self.weights_, epoch, 0
                else:
                    stale += 1
                    if stale >= st.patience:
                        stopped = True
                        break
        self._set_weights(best_w, sigma, p)
        self.history_ = history
        self.best_epoch_ = best_epoch
        self.best_score_ = float(best)
        self.n_epochs_ = history[-1]["epoch"]
        self.stopped_early_ = stopped
        self.n_samples_ = int(sum(len(xi) - 1 for xi in xs))
        self.n_trajectories_ = len(xs)
        self.device_ = str(device)
        self.fit_time_s_ = time.perf_counter() - t0
        return self

    def _set_weights(self, weights: dict[str, np.ndarray], sigma: np.ndarray,
                     preview_steps: int) -> None:
        h = self.settings.hidden
        shapes = {"init_w": (h, N_STATE), "init_b": (h,), "w_ih": (3 * h, N_INPUT),
                  "w_hh": (3 * h, h), "b_ih": (3 * h,), "b_hh": (3 * h,),
                  "out_w": (N_STATE, h), "out_b": (N_STATE,)}
        out = {}
        for k, shape in shapes.items():
            a = np.asarray(weights[k], dtype=float)
            if a.shape != shape:
                raise ValueError(f"weight {k} must have shape {shape} for {h} hidden units, "
                                 f"got {a.shape}")
            out[k] = a.copy()
        self.weights_ = out
        self.delta_scale_ = np.asarray(sigma, dtype=float).reshape(N_STATE).copy()
        self.preview_steps_ = int(preview_steps)
        self.preview_s_ = self.preview_steps_ * self.settings.dt
        self.n_parameters_ = int(sum(a.size for a in out.values()))
        self.n_bytes_ = 4 * self.n_parameters_

    def _score(self, xs, us) -> float:
        """Validation score: re-initialised runs, ``RMSE(v) / s_v + RMSE(F) / s_F``."""
        st = self.settings
        sq = np.zeros(2)
        n = 0
        for xi, ui in zip(xs, us, strict=True):
            err = self.simulate_horizons(xi, ui, st.val_horizon_s) - xi
            sq += np.sum(err**2, axis=0)
            n += len(xi)
        with np.errstate(invalid="ignore", over="ignore"):
            score = float(np.sum(np.sqrt(sq / n) / self._scale))
        return score if np.isfinite(score) else np.inf

    def torch_module(self, device: str | torch.device = "cpu") -> _Net:
        """A float32 ``torch.nn.Module`` with this model's weights (for gradient steps)."""
        self._require_fitted()
        net = _Net(self.settings.hidden)
        _load_into(net, self.weights_)
        return net.to(resolve_device(device))

    def with_weights(self, weights: dict[str, np.ndarray]) -> SequenceDriverModel:
        """A copy of this fitted model with other weights (same shapes; e.g. adapted ones)."""
        self._require_fitted()
        model = SequenceDriverModel(self.settings, device=self.device)
        for name, value in vars(self).items():
            if name.endswith("_"):
                setattr(model, name, value)
        model._set_weights(weights, self.delta_scale_, self.preview_steps_)
        return model

    # ------------------------------------------------------------------ prediction
    def simulate(self, x0, u_seq) -> np.ndarray:
        """Open-loop run from ``x0`` driven by the advisory ``u_seq`` (its own predictions fed
        back), with the contract of :meth:`KoopmanDriverModel.simulate`: the step
        ``k -> k+1`` uses ``u_seq[min(k + p, H - 1)]``.

        :param x0: ``(2,)`` or ``(n, 2)`` initial states [v m/s, F_tr N].
        :param u_seq: ``(H,)`` (shared) or ``(n, H)`` advisory speeds [m/s].
        :return: ``(H + 1, 2)``, or ``(n, H + 1, 2)`` for batched ``x0``; ``[0] == x0``.
        """
        self._require_fitted()
        x0 = np.asarray(x0, dtype=float)
        u_seq = np.asarray(u_seq, dtype=float)
        single = x0.ndim == 1
        x0b = np.atleast_2d(x0)
        if x0b.ndim != 2 or x0b.shape[1] != N_STATE:
            raise ValueError(f"x0 must have shape (2,) or (n, 2), got {x0.shape}")
        if u_seq.ndim == 1:
            u_seq = np.broadcast_to(u_seq, (len(x0b), len(u_seq)))
        if u_seq.ndim != 2 or len(u_seq) != len(x0b):
            raise ValueError(f"u_seq must have shape (H,) or ({len(x0b)}, H), got {u_seq.shape}")
        if not (np.all(np.isfinite(x0b)) and np.all(np.isfinite(u_seq))):
            raise ValueError("x0 and u_seq must be finite (found NaN or inf)")
        u_in = preview_input(u_seq, self.preview_steps_) / self.settings.speed_scale
        out = _rollout_np(self.weights_, self.delta_scale_, x0b / self._scale, u_in)
        out = out * self._scale
        out[:, 0] = x0b
        return out[0] if single else out

    def simulate_horizons(self, x, u, horizon_s: float) -> np.ndarray:
        """Open-loop prediction re-initialised from the measurement every ``horizon_s``, with
        the windows of :meth:`KoopmanDriverModel.simulate_horizons`.

        :param x: ``(T, 2)`` measured states (SI).
        :param u: ``(T,)`` advisory speeds [m/s].
        :param horizon_s: prediction horizon [s]; ``inf``: one open-loop run from ``x[0]``.
        :return: ``(T, 2)`` predictions; equal to ``x`` at every window start.
        """
        self._require_fitted()
        (x,), (u,) = _as_trajectories(x, u)
        t = len(x)
        starts, idx = horizon_windows(t, horizon_s, self.dt, self.preview_steps_)
        u_in = u[idx] / self.settings.speed_scale
        sim = _rollout_np(self.weights_, self.delta_scale_, x[starts] / self._scale, u_in)
        sim = sim.reshape(-1, N_STATE)[:t] * self._scale
        sim[starts] = x[starts]
        return sim

    def predict_one_step(self, x, u) -> np.ndarray:
        """Every next state from the measured history: the GRU reads the measured ``x_k`` (its
        hidden state started from ``x_0``) and predicts ``x_{k+1}``.

        :param x: ``(T, 2)`` measured states (SI).
        :param u: ``(T,)`` advisory speeds [m/s] (read ahead by the look-ahead).
        :return: ``(T - 1, 2)``: row ``k`` predicts ``x[k + 1]``.
        """
        self._require_fitted()
        (x,), (u,) = _as_trajectories(x, u)
        u_in = preview_input(u, self.preview_steps_)[None, :-1] / self.settings.speed_scale
        xs = x / self._scale
        out = _rollout_np(self.weights_, self.delta_scale_, xs[None, 0], u_in,
                          x_meas=xs[None, :-1])
        return out[0, 1:] * self._scale

    def predictor(self, u: np.ndarray) -> Callable[[np.ndarray, int, int], np.ndarray]:
        """:data:`koopenv.drivers.evaluation.Predictor` of this model on a log's advisory ``u``
        (read ahead past ``k1`` as far as the look-ahead needs, as
        :func:`~koopenv.drivers.evaluation.koopman_predictor` does)."""
        u = np.asarray(u, dtype=float)

        def predict(x0: np.ndarray, k0: int, k1: int) -> np.ndarray:
            return self.simulate(x0, u[k0: k1 + self.preview_steps_])[: k1 - k0 + 1]

        return predict

    def seat(self, *, name: str | None = None) -> SequenceSeatDriver:
        """This model as a batched driver for the env's seat (:class:`SequenceSeatDriver`)."""
        return SequenceSeatDriver(self, name=name)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write the model as ``.npz`` (float64 weights) with JSON metadata (no pickle),
        atomically (:func:`koopenv.atomic.write_atomic`).

        :param path: target file (written exactly there).
        :return: the path.
        """
        self._require_fitted()
        meta = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
                "settings": asdict(self.settings), "device": self.device,
                "preview_steps": self.preview_steps_, "diagnostics": self._diagnostics()}
        arrays = {**self.weights_, "delta_scale": self.delta_scale_,
                  "metadata_json": np.array(json.dumps(meta))}
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return write_atomic(Path(path), buf.getvalue())

    def _diagnostics(self) -> dict:
        keys = ("best_epoch_", "best_score_", "n_epochs_", "stopped_early_", "n_samples_",
                "n_trajectories_", "fit_time_s_", "device_", "history_")
        return {k: getattr(self, k) for k in keys if hasattr(self, k)}

    @classmethod
    def load(cls, path: str | os.PathLike) -> SequenceDriverModel:
        """Read a model written by :meth:`save` (never unpickles).

        :raises FileNotFoundError: no such file.
        :raises ValueError: naming the file and what is wrong: not an ``.npz`` archive
            (:func:`koopenv.fileio.read_model_npz`), unreadable metadata, another format or format
            version, missing or misshapen weights, non-finite weights.
        """
        data, meta = read_model_npz(path, FORMAT_NAME, FORMAT_VERSION,
                                    required=("delta_scale", *_WEIGHTS))
        bad = sorted(k for k, v in data.items()
                     if v.dtype.kind in "biufc" and not np.all(np.isfinite(v)))
        if bad:
            raise ValueError(f"{path}: non-finite values (NaN or inf) in {bad}; the file is "
                             "damaged or was saved from a diverged fit")
        try:
            known = {f.name for f in fields(SequenceSettings)}
            settings = SequenceSettings(**{k: v for k, v in meta["settings"].items()
                                           if k in known})
            model = cls(settings, device=meta.get("device", "auto"))
            model._set_weights({k: data[k] for k in _WEIGHTS}, data["delta_scale"],
                               meta["preview_steps"])
            for k, v in meta.get("diagnostics", {}).items():
                setattr(model, k, v)
        except (TypeError, ValueError, KeyError, AttributeError) as e:
            raise ValueError(f"{path}: {FORMAT_NAME} metadata do not make a model "
                             f"({type(e).__name__}: {e})") from e
        return model


# ---------------------------------------------------------------------------- online update
@dataclass(frozen=True)
class AdaptSettings:
    """Online adaptation of :class:`GradientAdapter`: the gradient-step counterpart of RLS."""

    steps: int = 1
    """Adam steps per refresh."""
    learning_rate: float = 1e-2
    """Adam step size (the offline training's)."""
    memory_s: float = 10.0
    """Data each refresh trains on: the last ``memory_s`` seconds seen [s] (RLS at
    ``lambda = 0.9`` and 1 s blocks remembers about 10 s)."""
    update_every_s: float = 1.0
    """Refresh period [s] (the paper's 1 s)."""
    grad_clip: float = 1.0
    """Largest gradient norm (clipped above)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.steps, int) and self.steps >= 1):
            raise ValueError(f"AdaptSettings.steps must be an integer >= 1, got {self.steps!r}")
        for name in ("learning_rate", "memory_s", "update_every_s", "grad_clip"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"AdaptSettings.{name} must be a positive number, got {v!r}")


class GradientAdapter:
    """A fitted :class:`SequenceDriverModel` kept current by a few gradient steps per refresh.

    Measurements arrive with :meth:`update_trajectory` (like
    :meth:`koopenv.drivers.rls.RLSKoopman.update_trajectory`); at the end of every
    ``update_every_s`` block the network takes ``steps`` Adam steps on the simulation error
    (the training loss of :meth:`SequenceDriverModel.fit`) of one open-loop run over the last
    ``memory_s`` of data, from its measured first state. :attr:`model` is the adapted model.
    Runs on the CPU in float32 (one small sequence per step).

    :param model: the fitted offline model (the starting point; not changed)
    :param settings: the adaptation's settings
    :param record: keep every refresh's model in :attr:`history`
    """

    def __init__(self, model: SequenceDriverModel, settings: AdaptSettings = AdaptSettings(),
                 *, record: bool = False) -> None:
        model._require_fitted()
        self.offline = model
        self.settings = settings
        self.dt = model.dt
        self._net = model.torch_module("cpu")
        self._opt = torch.optim.Adam(self._net.parameters(), lr=settings.learning_rate)
        self._sigma = torch.as_tensor(model.delta_scale_, dtype=torch.float32)
        self._scale = model._scale
        self._x: list[np.ndarray] = []
        self._u: list[np.ndarray] = []
        self._pending = 0
        self.model = model
        self.n_refreshes = 0
        """Refreshes so far."""
        self.update_time_s = 0.0
        """Wall time spent in refreshes so far [s]."""
        self.n_seen = 0
        """Samples consumed so far."""
        self.record = record
        self.history: list[tuple[int, SequenceDriverModel]] = []
        """With ``record``: ``(samples consumed, adapted model)`` after every refresh."""

    def update_trajectory(self, x, u, *, input_is_previewed: bool = False) -> None:
        """Consume measured samples ``x`` (T, 2) with their advisory ``u`` (T,); consecutive
        calls continue one trajectory (the first sample of a call repeats the last of the
        previous one, as with RLS).

        :param input_is_previewed: ``u`` already holds the model input ``u[k + p]``
        """
        (x,), (u,) = _as_trajectories(x, u, "update_trajectory")
        if not input_is_previewed:
            u = preview_input(u, self.offline.preview_steps_)
        if self._x:
            x, u = x[1:], u[1:]
        block = max(1, int(round(self.settings.update_every_s / self.dt)))
        memory = max(2, int(round(self.settings.memory_s / self.dt)))
        for xi, ui in zip(x, u, strict=True):
            self._pending += bool(self._x)  # transitions, not samples, fill a block
            self._x.append(xi)
            self._u.append(ui)
            self.n_seen += 1
            if len(self._x) > memory:
                del self._x[0], self._u[0]
            if self._pending >= block and len(self._x) >= 2:
                self._refresh()
                self._pending = 0

    def _refresh(self) -> None:
        t0 = time.perf_counter()
        st = self.settings
        x = torch.as_tensor(np.array(self._x) / self._scale, dtype=torch.float32)[None]
        u = torch.as_tensor(np.array(self._u[:-1]) / self.offline.settings.speed_scale,
                            dtype=torch.float32)[None]
        with _deterministic():
            for _ in range(st.steps):
                pred = self._net.rollout(x[:, 0], u, self._sigma)
                loss = ((pred[:, 1:] - x[:, 1:]) ** 2).sum(-1).mean()
                self._opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self._net.parameters(), st.grad_clip)
                self._opt.step()
        self.model = self.offline.with_weights(_export(self._net))
        self.n_refreshes += 1
        self.update_time_s += time.perf_counter() - t0
        if self.record:
            self.history.append((self.n_seen, self.model))


# ---------------------------------------------------------------------------- the seat
class SequenceSeatDriver:
    """A :class:`SequenceDriverModel` in the env's seat: a batched driver
    (``docs/driver_interface.md``).

    Each row keeps the GRU's hidden state and its own force; every 25 ms it reads the
    measured speed ``road.v_mps`` and the perceived advisory (the current one: in the loop the
    advice ahead is not known, as for the Koopman seats), steps the GRU and commands the
    predicted force. The force state is the model's own last command (the seat is not told
    what the stop guard let through). Deterministic: the Generator of ``reset`` is not used.
    ``reset_rows`` and ``step(..., active=)`` make a vector env equal N single envs.

    :param model: a fitted model
    :param name: what ``info["driver"]`` reports (default ``"gru"``)
    """

    batched = True

    def __init__(self, model: SequenceDriverModel, *, name: str | None = None) -> None:
        model._require_fitted()
        self.weights = {k: v.copy() for k, v in model.weights_.items()}
        self.sigma = model.delta_scale_.copy()
        self.scale = model._scale.copy()
        self.inv_sv = 1.0 / model.settings.speed_scale
        self.name = name or "gru"
        self.h = np.zeros((0, model.settings.hidden))
        self.f = np.zeros(0)

    def _init_h(self, v: np.ndarray, f: np.ndarray) -> np.ndarray:
        x0 = np.column_stack([v, f]) / self.scale
        return np.tanh(_affine(x0, self.weights["init_w"], self.weights["init_b"]))

    def reset(self, v0_mps, f0_n, *, rng=None) -> None:
        """Start every row from ``(v0, f0)`` (arrays (N,))."""
        v = np.asarray(v0_mps, dtype=float).reshape(-1)
        f = np.broadcast_to(np.asarray(f0_n, dtype=float), v.shape).copy()
        self.h = self._init_h(v, f)
        self.f = f

    def reset_rows(self, rows, v0_mps, f0_n, *, rngs=None) -> None:
        """Start only ``rows`` (an autoreset); the other rows drive on."""
        rows = np.asarray(rows, dtype=int).reshape(-1)
        v = np.broadcast_to(np.asarray(v0_mps, dtype=float), rows.shape)
        f = np.broadcast_to(np.asarray(f0_n, dtype=float), rows.shape)
        n = int(rows.max()) + 1 if rows.size else 0
        if len(self.f) < n:  # first use: grow to the env's rows
            grow = n - len(self.f)
            self.h = np.vstack([self.h, np.zeros((grow, self.h.shape[1]))])
            self.f = np.concatenate([self.f, np.zeros(grow)])
        self.h[rows] = self._init_h(v, f)
        self.f[rows] = f

    def step(self, v_adv_mps, road, *, active=None) -> np.ndarray:
        """The force commands (N,) [N] for the next 25 ms; rows not ``active`` are left
        alone (their command is their last one)."""
        v = np.asarray(road.v_mps, dtype=float)
        x_in = np.column_stack([v, self.f]) / self.scale
        z = np.column_stack([x_in, np.asarray(v_adv_mps, dtype=float) * self.inv_sv])
        h = _gru_np(self.weights, self.h, z)
        x_next = x_in + self.sigma * _affine(h, self.weights["out_w"], self.weights["out_b"])
        f = x_next[:, 1] * self.scale[1]
        if active is None:
            self.h, self.f = h, f
        else:
            act = np.asarray(active, dtype=bool)
            self.h = np.where(act[:, None], h, self.h)
            self.f = np.where(act, f, self.f)
        return self.f.copy()
