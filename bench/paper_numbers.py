"""The paper's Tables 1 and 2 (MSE_400, Sinkhorn, MSE_Ekin), transcribed from
Toshev et al., ICML 2024, keyed by (scene, row label).

Table 2 (SEGNN) in the Markdown copy has its row labels shifted down by one inside each scene
("SEGNN" / scene name / "SEGNN_g" / "SEGNN_g,p"); its caption says "same structure as Table 1",
and the text confirms Table 1's order (e.g. "moving the external force out of the 2D RPF case
results in a 40 times lower kinetic energy error": 4.3e-3 -> 1.2e-4 is row 2, SEGNN_g; "particles
falling through the bottom wall" on DAM with the force treatment: row 2, E_kin 1.9e+1). The
values below follow Table 1's row order.
"""

from __future__ import annotations

GNS = {
    ("tgv2d", "GNS"): (5.3e-4, 5.4e-7, 5.6e-7),
    ("tgv2d", "GNS_p"): (4.8e-4, 1.7e-8, 4.8e-7),
    ("rpf2d", "GNS"): (2.7e-2, 3.6e-7, 4.3e-3),
    ("rpf2d", "GNS_g"): (2.7e-2, 2.7e-7, 3.7e-4),
    ("rpf2d", "GNS_g,p"): (2.7e-2, 2.9e-8, 4.1e-4),
    ("rpf2d", "GNS_g,p,ν"): (2.7e-2, 3.0e-8, 1.4e-4),
    ("ldc2d", "GNS"): (3.3e-2, 3.1e-4, 1.1e-4),
    ("ldc2d", "GNS_p"): (1.6e-2, 2.8e-7, 1.2e-6),
    ("dam2d", "GNS"): (1.9e-1, 3.8e-2, 4.6e-2),
    ("dam2d", "GNS_g"): (8.0e-2, 1.3e-2, 9.4e-3),
    ("dam2d", "GNS_p"): (9.7e-2, 7.1e-3, 5.8e-3),
    ("dam2d", "GNS_g,p"): (8.4e-2, 7.5e-3, 2.1e-3),
    ("tgv3d", "GNS"): (4.8e-2, 4.1e-6, 3.6e-2),
    ("tgv3d", "GNS_p"): (4.6e-2, 9.0e-7, 4.2e-2),
    ("rpf3d", "GNS"): (2.3e-2, 4.4e-7, 1.7e-5),
    ("rpf3d", "GNS_g"): (2.3e-2, 4.4e-7, 4.1e-5),
    ("rpf3d", "GNS_p"): (2.3e-2, 1.0e-7, 1.5e-5),
    ("rpf3d", "GNS_g,p"): (2.3e-2, 1.3e-7, 4.1e-5),
    ("ldc3d", "GNS"): (3.2e-2, 2.0e-5, 1.3e-7),
    ("ldc3d", "GNS_p"): (3.2e-2, 1.1e-6, 2.9e-8),
}

SEGNN = {
    ("tgv2d", "SEGNN"): (4.0e-4, 4.4e-7, 3.9e-7),
    ("tgv2d", "SEGNN_p"): (3.8e-4, 1.5e-8, 2.8e-7),
    ("rpf2d", "SEGNN"): (2.7e-2, 3.3e-7, 4.3e-3),
    ("rpf2d", "SEGNN_g"): (2.8e-2, 3.3e-7, 1.2e-4),
    ("rpf2d", "SEGNN_g,p"): (2.8e-2, 3.5e-8, 1.6e-4),
    ("rpf2d", "SEGNN_g,p,ν"): (2.8e-2, 3.8e-8, 7.3e-4),
    ("ldc2d", "SEGNN"): (7.6e-2, 2.3e-3, 9.1e0),
    ("ldc2d", "SEGNN_p"): (1.8e-2, 5.8e-7, 1.6e-5),
    ("dam2d", "SEGNN"): (1.5e-1, 3.4e-2, 1.9e-2),
    ("dam2d", "SEGNN_g"): (1.6e-1, 2.1e-2, 1.9e1),
    ("dam2d", "SEGNN_p"): (1.2e-1, 9.4e-3, 1.2e-2),
    ("dam2d", "SEGNN_g,p"): (8.6e-2, 4.9e-3, 2.6e-3),
    ("tgv3d", "SEGNN"): (4.2e-2, 6.1e-6, 2.4e-2),
    ("tgv3d", "SEGNN_p"): (4.1e-2, 6.0e-7, 2.7e-2),
    ("rpf3d", "SEGNN"): (1.2e-1, 1.0e-4, 1.5e3),
    ("rpf3d", "SEGNN_g"): (2.6e-2, 1.3e-5, 1.8e-2),
    ("rpf3d", "SEGNN_p"): (2.7e-2, 2.6e-6, 9.5e-3),
    ("rpf3d", "SEGNN_g,p"): (2.6e-2, 7.9e-7, 5.7e-3),
    ("ldc3d", "SEGNN"): (3.3e-2, 2.3e-5, 1.7e-7),
    ("ldc3d", "SEGNN_p"): (3.3e-2, 2.0e-6, 1.8e-7),
}

TABLE3 = {
    "tgv2d": (5, 0.02, None),
    "rpf2d": (3, 0.02, 0.2),
    "ldc2d": (5, 0.03, None),
    "dam2d": (3, 0.03, None),
    "tgv3d": (1, 0.01, None),
    "rpf3d": (1, 0.005, None),
    "ldc3d": (1, 0.02, None),
}

# Table 4 (GPU): t_gt [ms] for 100 SPH steps, then GNS-10-128 / SEGNN-10-64 at l = 0, 1, 3, 5
TABLE4 = {
    ("rpf2d", "gns"): (43.0, (10.7, 11.0, 13.3, 14.4)),
    ("rpf2d", "segnn"): (43.0, (24.9, 25.9, 28.4, 30.4)),
    ("rpf3d", "gns"): (424.0, (23.8, 32.5, 50.4, 68.0)),
    ("rpf3d", "segnn"): (424.0, (97.9, 106.0, 124.0, 141.0)),
}


def paper_values(model: str) -> dict[tuple[str, str], tuple[float, float, float]]:
    """The paper's Table 1 (GNS) or 2 (SEGNN) cells; none for a model the paper does not have."""
    return {"gns": GNS, "segnn": SEGNN}.get(model, {})
