"""simulate --scenario writes the certificate of the checkpoint flown in each stretch of the run."""

from __future__ import annotations

import numpy as np

from slungsim.cli import main


def test_certificate_follows_a_checkpoint_swap(tmp_path):
    sc = tmp_path / "swap.yaml"
    sc.write_text(
        "trajectory: figure8\nduration: 0.4\nevents:\n  - {at: 0.2, action: checkpoint, name: acc2026_authors}\n"
    )
    out = tmp_path / "o.npz"
    assert main(["simulate", "--scenario", str(sc), "--out", str(out), "--quiet"]) == 0
    eig = np.load(out)["ccm_max_eig"]
    assert eig.shape == (40,)
    # the shipped default contracts at the reference; the authors' networks do not (p1 = 0)
    assert (eig[:20] < 0).all() and (eig[20:] > 0).all(), eig
