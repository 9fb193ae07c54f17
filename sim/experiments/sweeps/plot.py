"""A sweep's gain figure from its results.csv: the flying-time gain over a reference policy (default: no
charging) along one swept key, one line per value of another, one panel per learned policy; the
oracle's gain dashed.

    python -m sim.experiments.sweeps.plot DIR/results.csv OUT.png [--x radio.pt_w] [--hue radio.separation_m]
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from companion.core.errors import UserError


def _read(path: Path) -> list[dict[str, str]]:
    try:
        with open(path, newline="") as f:
            return list(csv.DictReader(f))
    except OSError as e:
        raise UserError(f"{path}: cannot read a sweep's results.csv ({e})") from None


def plot_gain(csv_path: str | Path, png_path: str | Path, x: str = "radio.pt_w", hue: str = "radio.separation_m",
              versus: str = "no-charge") -> Path:
    from sim.experiments.figures import PNG_META, pyplot

    rows = _read(Path(csv_path))
    col = f"diff_vs_{versus}_min"
    if not rows or any(k not in rows[0] for k in (x, hue, col)):
        raise UserError(f"{csv_path}: expected columns {x}, {hue} and {col} (sweep {x} and {hue}, evaluate {versus})")
    learned = sorted({r["policy"] for r in rows if r["policy"].startswith("q-")})
    # (policy, hue, x) -> per-seed gains
    gains: dict[tuple[str, float, float], list[float]] = defaultdict(list)
    for r in rows:
        if r[col] != "":
            gains[(r["policy"], float(r[hue]), float(r[x]))].append(float(r[col]))
    hues = sorted({h for _, h, _ in gains})
    plt = pyplot()
    fig, axes = plt.subplots(1, len(learned), figsize=(5.4 * len(learned), 4.2), sharey=True, squeeze=False)
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, len(hues)))
    for ax, pol in zip(axes[0], learned, strict=True):
        for h, c in zip(hues, colours, strict=True):
            xs = sorted(xv for p, hv, xv in gains if p == pol and hv == h)
            ys = [np.mean(gains[(pol, h, xv)]) for xv in xs]
            se = [np.std(gains[(pol, h, xv)], ddof=1) / np.sqrt(len(gains[(pol, h, xv)]))
                  if len(gains[(pol, h, xv)]) > 1 else 0.0 for xv in xs]
            ax.errorbar(xs, ys, yerr=se, color=c, marker="o", ms=4, capsize=2, label=f"{pol}, {hue} = {h:g}")
            ox = sorted(xv for p, hv, xv in gains if p == "oracle" and hv == h)
            if ox:
                ax.plot(ox, [gains[("oracle", h, xv)][0] for xv in ox], color=c, ls="--", lw=1,
                        label=f"oracle, {hue} = {h:g}")
        ax.set_title(pol)
        ax.set_xlabel(x)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel(f"flying-time gain over {versus} (min per rUAV)")
    fig.tight_layout()
    png_path = Path(png_path)
    fig.savefig(png_path, dpi=110, metadata=PNG_META)
    plt.close(fig)
    return png_path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.experiments.sweeps.plot", description=__doc__.splitlines()[0])
    p.add_argument("csv")
    p.add_argument("png")
    p.add_argument("--x", default="radio.pt_w")
    p.add_argument("--hue", default="radio.separation_m")
    p.add_argument("--versus", default="no-charge")
    args = p.parse_args(argv)
    try:
        print(plot_gain(args.csv, args.png, args.x, args.hue, args.versus))
    except UserError as e:
        print(f"sim.experiments.sweeps.plot: error: {e}", file=sys.stderr)
        return UserError.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
