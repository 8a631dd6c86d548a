"""Flying a planned trajectory: time-varying LQR along it, and the closed-loop replay check.

A bound is only as good as its trajectory flown on the real plant. :func:`replay` flies the
optimal inputs as a feedforward on the FMU's own stepper class with a stabilizing feedback
``u = sat(u_ff(t) - K(t) (x - x_ff(t)))``, the gains ``K(t)`` from a discrete Riccati
recursion along the trajectory (:func:`tv_lqr`), then holds the final trim with the last
gain until the stop time. Its largest deviation over the run, divided by the bound, is the
replay ratio: 1 where the plan is the plant's, above 1 where the plan leans on a
transcription error or an unstable mode the held inputs cannot hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from morphsim.aircraft.stepper import Stepper
from morphsim.control.schedule import MorphingSchedule
from morphsim.errors import InputError

__all__ = ["TRACKING_Q", "TRACKING_R", "Replay", "replay", "tv_lqr"]

#: The LQR weights: one unit of cost for 1 m/s, 1 deg, 1 deg/s, 1 deg, 1 m of state error,
#: and for 1 deg of elevator and 1 % of throttle.
_DEG = math.pi / 180.0
TRACKING_Q = np.diag([1.0, 1 / _DEG**2, 1 / _DEG**2, 1 / _DEG**2, 1.0])
TRACKING_R = np.diag([1 / _DEG**2, 1.0])


def tv_lqr(
    Phi: np.ndarray, Gamma: np.ndarray, Q: np.ndarray = TRACKING_Q, R: np.ndarray = TRACKING_R
) -> np.ndarray:
    """The gains (n, 2, 5) of the discrete time-varying LQR along ``x_{k+1} = Phi_k x_k +
    Gamma_k u_k`` (n steps), with the stage costs ``x' Q x + u' R u``. The recursion starts
    from the stationary solution at the last step (iterated to convergence), so the gain at
    the end is the one that then holds the final trim."""
    n = len(Phi)
    P = Q.copy()
    A, B = Phi[-1], Gamma[-1]
    for _ in range(20000):  # the stationary Riccati solution at the final trim
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        nxt = Q + A.T @ P @ (A - B @ K)
        nxt = 0.5 * (nxt + nxt.T)
        if np.max(np.abs(nxt - P)) <= 1e-12 * max(1.0, np.max(np.abs(P))):
            P = nxt
            break
        P = nxt
    gains = np.empty((n, 2, 5))
    for k in range(n - 1, -1, -1):
        A, B = Phi[k], Gamma[k]
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        gains[k] = K
        P = Q + A.T @ P @ (A - B @ K)
        P = 0.5 * (P + P.T)
    if not np.all(np.isfinite(gains)):
        raise InputError("the tracking LQR diverged along the trajectory")
    return gains


@dataclass(frozen=True)
class Replay:
    """The trajectory flown in closed loop: the largest |V - V_ref| (m/s) and |h - h_ref| (m)
    over the run, and the time (s) of the largest."""

    max_abs_dV_mps: float
    max_abs_dH_m: float
    worst_time_s: float

    @property
    def worst(self) -> float:
        return max(self.max_abs_dV_mps, self.max_abs_dH_m)


def replay(
    stepper: Stepper,
    schedule: MorphingSchedule,
    t: np.ndarray,
    x_ff: np.ndarray,
    u_ff: np.ndarray,
    gains: np.ndarray,
    u_low,
    u_high,
    u_end,
    stop_time_s: float,
    V_ref_mps: float,
    h_ref_m: float,
) -> Replay:
    """Fly ``stepper`` (at the state ``x_ff[0]`` at ``t[0]``) along the plan: ``t`` (n + 1,)
    the communication points, ``x_ff`` (n + 1, 5) the planned states, ``u_ff`` (n, 2) the
    held inputs and ``gains`` (n, 2, 5); then from ``t[-1]`` to ``stop_time_s`` it holds
    ``u_end`` with the last gain about ``x_ff[-1]``. The inputs are saturated to
    ``[u_low, u_high]``, as the controllers saturate theirs."""
    step = float(t[1] - t[0])
    low, high = np.asarray(u_low, float), np.asarray(u_high, float)
    x = np.asarray(x_ff[0], float)
    stepper.state = x
    worst = [0.0, 0.0, float(t[0])]

    def record(x, time):
        dV, dH = abs(x[0] - V_ref_mps), abs(x[4] - h_ref_m)
        if dV > worst[0]:
            worst[0] = dV
        if dH > worst[1]:
            worst[1] = dH
        if max(dV, dH) >= max(worst[0], worst[1]):
            worst[2] = time

    record(x, t[0])
    n_after = max(0, round((stop_time_s - t[-1]) / step))
    for k in range(len(u_ff) + n_after):
        if k < len(u_ff):
            ref, u_plan, K = x_ff[k], u_ff[k], gains[k]
        else:
            ref, u_plan, K = x_ff[-1], np.asarray(u_end, float), gains[-1]
        u = np.clip(u_plan - K @ (x - ref), low, high)
        time = float(t[0]) + k * step
        x = np.array(stepper.advance(step, float(u[0]), float(u[1]), schedule(time)))
        record(x, time + step)
    return Replay(worst[0], worst[1], worst[2])
