"""Figures in the style of the paper's simulation section (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _first(a: np.ndarray, batched: bool) -> np.ndarray:
    return a[0] if batched else a


def plot_runs(runs: dict[str, dict[str, np.ndarray]], path: str | Path | None = None, *, title: str = ""):
    """Payload path against reference, position error and UDE errors against time.

    runs: label -> traces.npz-style dict (t, x, x_ref, payload_error, ude_T_err, ude_perp_err);
    a batched run shows its first scenario. Written to ``path`` when given (returns None),
    else the matplotlib Figure is returned.
    """
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    ax_path, ax_err, ax_ude = axes
    ref_drawn = False
    for label, tr in runs.items():
        batched = tr["x"].ndim == 3
        t = tr["t"]
        x, xr = _first(tr["x"], batched), _first(tr["x_ref"], batched)
        if not ref_drawn:
            ax_path.plot(xr[:, 0], xr[:, 1], "k--", lw=1.2, label="reference")
            ref_drawn = True
        ax_path.plot(x[:, 0], x[:, 1], lw=1.2, label=label)
        err = np.linalg.norm(_first(tr["payload_error"], batched), axis=-1)
        ax_err.plot(t, err, lw=1.2, label=label)
        if "UDE off" not in label:
            ax_ude.plot(t, _first(tr["ude_T_err"], batched), lw=1.2, label=rf"$|\tilde\delta_T|$ ({label})")
            perp = _first(tr["ude_perp_err"], batched)
            for j in range(perp.shape[-1]):
                ax_ude.plot(t, perp[:, j], lw=0.9, label=rf"$|\tilde\delta_{{\perp,{j + 1}}}|$")
    ax_path.set(xlabel="x [m]", ylabel="y [m]", title="payload path")
    ax_path.axis("equal")
    ax_err.set(xlabel="t [s]", ylabel=r"$|x_p - x_p^*|$ [m]", title="payload position error", yscale="log")
    ax_ude.set(xlabel="t [s]", ylabel="[N]", title="UDE estimation errors", yscale="log")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is None:
        return fig
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return None
