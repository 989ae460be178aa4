"""Air-velocity fields: Dryden turbulence (MIL-HDBK-1797, low altitude) and the 1-cosine gust.

Pure arithmetic, no run state: the disturbance kinds in ``sim_core.disturbance`` hold the
state and turn the air velocity into drag.

Dryden, low altitude (h < 1000 ft), in wind axes (u along the mean wind's horizontal
direction, v horizontal to its left, w up), airspeed V, unit-intensity white noise in:

    H_u(s) = sigma_u sqrt(2 L_u / V) / (1 + (L_u / V) s)
    H_v(s) = sigma_v sqrt(2 L_v / V) (1 + 2 sqrt(3) (L_v / V) s) / (1 + 2 (L_v / V) s)^2
    H_w(s) = sigma_w sqrt(2 L_w / V) (1 + 2 sqrt(3) (L_w / V) s) / (1 + 2 (L_w / V) s)^2

whose one-sided spectra in rad/s, Phi(omega) = |H(j omega)|^2 / pi, are the handbook's
(``psd``), each with variance sigma^2. Length scales (h in ft): L_u = 2 L_v = h / (0.177 +
0.000823 h)^1.2, L_w = h / 2. Intensities from the wind speed at 20 ft, W_20: sigma_w = 0.1
W_20, sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4.

The filters are discretised exactly (matrix exponential and the Van Loan integral of the
noise), so the sampled process is the continuous one sampled, at any step.
"""

from __future__ import annotations

import math

import torch

FT = 0.3048  # m per ft
LOW_ALTITUDE_MAX_M = 1000 * FT


def _poly(h_m: float) -> float:
    return 0.177 + 0.000823 * (h_m / FT)


def low_altitude_scales(h_m: float) -> tuple[float, float, float]:
    """(L_u, L_v, L_w) [m] at altitude h_m [m], MIL-HDBK-1797 low-altitude form."""
    h_ft = h_m / FT
    L_u = h_ft / _poly(h_m) ** 1.2
    return L_u * FT, 0.5 * L_u * FT, 0.5 * h_ft * FT


def low_altitude_intensities(w20: float, h_m: float) -> tuple[float, float, float]:
    """(sigma_u, sigma_v, sigma_w) [m/s] from the wind speed w20 [m/s] at 20 ft."""
    sw = 0.1 * w20
    su = sw / _poly(h_m) ** 0.4
    return su, su, sw


def psd(f_hz, sigma: float, L: float, V: float, axis: str):
    """One-sided Dryden PSD [(m/s)^2/Hz] at frequencies f_hz (array-like) for axis 'u', 'v' or 'w'.

    Integrates to sigma^2 over 0 < f < inf.
    """
    import numpy as np

    w = 2 * math.pi * np.asarray(f_hz, dtype=float)
    if axis == "u":
        phi = sigma**2 * (2 * L / (math.pi * V)) / (1 + (L * w / V) ** 2)
    else:
        phi = sigma**2 * (2 * L / (math.pi * V)) * (1 + 12 * (L * w / V) ** 2) / (1 + 4 * (L * w / V) ** 2) ** 2
    return 2 * math.pi * phi  # per Hz, not per rad/s


def state_space(sigma: tuple[float, float, float], L: tuple[float, float, float], V: float):
    """(A (5, 5), Bn (5, 3), C (3, 5)) of the three filters, states [u | v, v' | w, w']."""
    A = torch.zeros(5, 5, dtype=torch.float64)
    Bn = torch.zeros(5, 3, dtype=torch.float64)
    C = torch.zeros(3, 5, dtype=torch.float64)
    a = L[0] / V
    A[0, 0], Bn[0, 0], C[0, 0] = -1 / a, 1.0, sigma[0] * math.sqrt(2 * L[0] / V) / a
    for k, i in ((1, 1), (2, 3)):  # v, w: K (1 + b s) / (1 + a s)^2 in controllable form
        a, b = 2 * L[k] / V, 2 * math.sqrt(3) * L[k] / V
        K = sigma[k] * math.sqrt(2 * L[k] / V)
        A[i, i + 1] = 1.0
        A[i + 1, i], A[i + 1, i + 1] = -1 / a**2, -2 / a
        Bn[i + 1, k] = 1.0
        C[k, i], C[k, i + 1] = K / a**2, K * b / a**2
    return A, Bn, C


def discretize(A: torch.Tensor, Bn: torch.Tensor, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(Ad, S): x_{k+1} = Ad x_k + S n_k, n_k ~ N(0, I), the exact sampling of dx = A x dt + Bn dW."""
    n = A.shape[0]
    M = torch.zeros(2 * n, 2 * n, dtype=torch.float64)
    M[:n, :n], M[:n, n:], M[n:, n:] = -A, Bn @ Bn.T, A.T
    E = torch.linalg.matrix_exp(M * dt)
    Ad = E[n:, n:].T
    Q = Ad @ E[:n, n:]
    return Ad, _sqrtm_psd(0.5 * (Q + Q.T))


def stationary_cov_sqrt(A: torch.Tensor, Bn: torch.Tensor) -> torch.Tensor:
    """S with S S^T = P, A P + P A^T + Bn Bn^T = 0: to start the filters in their steady state."""
    n = A.shape[0]
    eye = torch.eye(n, dtype=torch.float64)
    K = torch.kron(eye, A) + torch.kron(A, eye)
    P = torch.linalg.solve(K, -(Bn @ Bn.T).reshape(-1)).reshape(n, n)
    return _sqrtm_psd(0.5 * (P + P.T))


def _sqrtm_psd(P: torch.Tensor) -> torch.Tensor:
    # eigh, not Cholesky: the second-order blocks' covariance over a short step is nearly singular
    lam, U = torch.linalg.eigh(P)
    return U * lam.clamp_min(0).sqrt()


def wind_axes(mean_wind: tuple[float, float, float]) -> torch.Tensor:
    """(3, 3) columns [e_u, e_v, e_w]: e_u along the mean wind's horizontal part (x when calm), e_w up."""
    h = math.hypot(mean_wind[0], mean_wind[1])
    cu, su = (mean_wind[0] / h, mean_wind[1] / h) if h > 1e-9 else (1.0, 0.0)
    return torch.tensor([[cu, -su, 0.0], [su, cu, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def one_minus_cosine(t: float, t0: float, rise_s: float, amplitude: float) -> float:
    """(amplitude / 2)(1 - cos(pi (t - t0) / rise_s)) for t0 <= t <= t0 + 2 rise_s, else 0: the peak
    is at t0 + rise_s (the handbook's d_m / V)."""
    tau = t - t0
    if tau < 0 or tau > 2 * rise_s:
        return 0.0
    return 0.5 * amplitude * (1 - math.cos(math.pi * tau / rise_s))
