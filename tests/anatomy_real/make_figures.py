"""Slice figures of the real CBCT case with the estimated and the hand-checked landmarks.

.venv/bin/python tests/anatomy_real/make_figures.py   ->  docs/figures/real_*.png
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT.parent / "shared" / "anatomy" / "cbct_upper_airway_label.nii.gz"
OUT = ROOT / "docs" / "figures"


def main() -> None:
    from conftest import cbct_axes  # this folder is on sys.path when the script runs
    from swabsim.anatomy.volume import load_volume, mask_of
    from swabsim.anatomy.volume_landmarks import volume_landmarks
    from swabsim.anatomy.volume_septum import close_septal_leaks

    vol = load_volume(REAL)
    raw = mask_of(vol, 1)
    axes = cbct_axes(vol)
    mask, sides, leaks = close_septal_leaks(raw, axes)
    marks, rep = volume_landmarks(mask, vol, axes, sides=sides, choana_mm=leaks["choanae_behind_tip_mm"])
    hand = json.loads((Path(__file__).with_name("hand_landmarks.json")).read_text())
    ijk = lambda p: np.asarray(p, float) / 0.5
    closed = raw & ~mask
    OUT.mkdir(parents=True, exist_ok=True)

    def show(axis, img, cl, extent, title):
        rgb = np.zeros(img.shape + (3,))
        rgb[img] = 0.85
        rgb[cl] = [1.0, 0.1, 0.1]
        axis.imshow(np.transpose(rgb, (1, 0, 2)), origin="lower", extent=extent)
        axis.set_title(title, fontsize=9)

    # 1. nostrils, axial
    fig, a = plt.subplots(1, 1, figsize=(6, 5))
    k = 137
    show(
        a,
        mask[140:220, 50:110, k],
        closed[140:220, 50:110, k],
        [140, 220, 50, 110],
        f"axial k = {k}: the openings under the vestibules (i: right -> left, j: front -> back)",
    )
    t = np.linspace(0, 2 * np.pi, 60)
    openings = rep["nostril_openings"]
    for key, hk in (("right", "nostril_right"), ("left", "nostril_left")):
        e = openings[key]
        c = ijk(e["center"])
        pts = (
            c
            + np.outer(np.cos(t), np.asarray(e["axes"][0]) * e["semi_axes"][0] / 0.5)
            + np.outer(np.sin(t), np.asarray(e["axes"][1]) * e["semi_axes"][1] / 0.5)
        )
        a.plot(pts[:, 0], pts[:, 1], "c-", lw=1.2)
        a.plot(c[0], c[1], "c+", ms=10, label=f"estimated {key} opening")
        h = hand[hk]["ijk"]
        a.plot(h[0], h[1], "yx", ms=9, mew=2, label=f"hand {hk}")
    a.legend(fontsize=6, loc="upper right")
    a.set_xlabel("i (voxel, 0.5 mm)")
    a.set_ylabel("j")
    fig.tight_layout()
    fig.savefig(OUT / "real_nostrils.png", dpi=110)
    plt.close(fig)

    # 2. septum and leaks, coronal
    coef = rep["septum_midplane_vox"]
    fig, axs = plt.subplots(1, 4, figsize=(16, 5))
    for a, j in zip(axs, (56, 80, 90, 125), strict=True):
        show(
            a,
            mask[140:230, j, 130:240],
            closed[140:230, j, 130:240],
            [140, 230, 130, 240],
            f"coronal j = {j} ({(j - 50) * 0.5:.0f} mm behind the tip); red: closed",
        )
        kk = np.arange(130, 240)
        a.plot(coef[0] + coef[1] * j + coef[2] * kk, kk, "c-", lw=1, label="estimated septum plane")
        for g in hand["septum_gap_centres"]["ijk"]:
            if g[1] == j:
                a.plot(g[0], g[2], "yx", ms=9, mew=2, label="hand gap centre")
        a.legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    fig.savefig(OUT / "real_septum.png", dpi=100)
    plt.close(fig)

    # 3. floor, palate, target, sagittal
    i = 172
    fig, a = plt.subplots(1, 1, figsize=(9, 6))
    show(
        a,
        mask[i, 40:250, 20:240],
        closed[i, 40:250, 20:240],
        [40, 250, 20, 240],
        f"sagittal i = {i} (right passage; j: front -> back, k: up)",
    )
    fl = rep["floor"]
    jj = np.arange(50, 250)
    d = (jj - 50) * 0.5
    a.plot(
        jj, (fl["intercept_mm"] + fl["slope"] * d) / 0.5, "c-", lw=1, label="estimated floor (palate line)"
    )
    fp = np.array(hand["floor_points"]["ijk"])
    a.plot(fp[:, 1], fp[:, 2], "yx", ms=7, mew=2, label="hand floor points")
    tc = ijk(marks["target"]["center"])
    a.plot(tc[1], tc[2], "m+", ms=14, mew=2, label="estimated target")
    nv = np.asarray(marks["target"]["normal"]) / 0.5 * 6
    a.arrow(tc[1], tc[2], nv[1], nv[2], color="m", width=0.5)
    ht = hand["target_right"]["ijk"]
    a.plot(ht[1], ht[2], "yx", ms=10, mew=2, label="hand target")
    c = ijk(marks["nostril"]["center"])
    a.plot(c[1], c[2], "c+", ms=12, mew=2, label="nostril ellipse centre (top of the vestibule)")
    a0 = np.asarray(marks["nostril"]["axes"][0]) * marks["nostril"]["semi_axes"][0] / 0.5
    a.plot(
        [c[1] - a0[1], c[1] + a0[1]],
        [c[2] - a0[2], c[2] + a0[2]],
        "c-",
        lw=2,
        label="its section (long axis)",
    )
    oc = ijk(openings["right"]["center"])
    a.plot(oc[1], oc[2], "g+", ms=12, mew=2, label="the opening under the vestibule")
    a.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(OUT / "real_sagittal.png", dpi=100)
    plt.close(fig)

    # 4. the insertion ellipse: the coronal section at the top of the right vestibule
    e = marks["nostril"]
    c = ijk(e["center"])
    j = round(c[1])
    fig, a = plt.subplots(1, 1, figsize=(6, 6))
    show(
        a,
        mask[140:215, j, 120:190],
        closed[140:215, j, 120:190],
        [140, 215, 120, 190],
        f"coronal j = {j} ({(j - 50) * 0.5:.1f} mm behind the tip): the nostril ellipse",
    )
    pts = (
        c
        + np.outer(np.cos(t), np.asarray(e["axes"][0]) * e["semi_axes"][0] / 0.5)
        + np.outer(np.sin(t), np.asarray(e["axes"][1]) * e["semi_axes"][1] / 0.5)
    )
    a.plot(pts[:, 0], pts[:, 2], "c-", lw=1.5, label="nostril ellipse (right)")
    a.plot(c[0], c[2], "c+", ms=12, mew=2)
    a.axhline((fl["intercept_mm"] + fl["slope"] * (j - 50) * 0.5) / 0.5, color="y", lw=1, label="nasal floor")
    a.legend(fontsize=7, loc="upper right")
    a.set_xlabel("i (voxel, 0.5 mm; patient right -> left)")
    a.set_ylabel("k (up)")
    fig.tight_layout()
    fig.savefig(OUT / "real_nostril_ellipse.png", dpi=110)
    plt.close(fig)
    print("wrote", sorted(p.name for p in OUT.glob("real_*.png")))


if __name__ == "__main__":
    main()
