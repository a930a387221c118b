"""A to-scale drawing of the system and an animated GIF of a run.

The drawing is in metres: the cart (UGV) at x on the ground, the rod of
length L at inclination alpha from the joint, its centre of mass at d_G, the
UAV at the rod's tip with its body across its thrust direction beta, the
thrust u1 and the UGV force u3 as arrows (1 N drawn as ``force_scale`` m).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import sys

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import to_rgb
from matplotlib.patches import FancyArrowPatch, Rectangle  # noqa: E402
from PIL import Image
from tqdm import tqdm

from ...config import load_experiment
from ...outdir import record_file
from ...plotting import figure_title
from ...results import atomic_path
from ...spec import ConfigError
from .model import ModelParams  # noqa: E402

__all__ = ["draw_system", "animate_run"]

CART_W, CART_H = 0.3, 0.12
UAV_SPAN = 0.25


def _arrow(ax, start, vec, color, label=None):
    arr = FancyArrowPatch(start, (start[0] + vec[0], start[1] + vec[1]), arrowstyle="-|>", mutation_scale=12,
                          color=color, lw=1.8, label=label)
    ax.add_patch(arr)
    return arr


def draw_system(ax: plt.Axes, x: float, alpha: float, beta: float, u1: float, u3: float, model: ModelParams,
                labels: bool = False, force_scale: float = 0.3) -> list:
    """Draw the system at one instant on ``ax`` (metres); return the artists.

    Parameters
    ----------
    x, alpha, beta
        Cart position [m], rod inclination [rad], UAV attitude [rad].
    u1, u3
        Thrust [N] and UGV force [N], drawn as arrows.
    labels
        Annotate x, alpha, beta, L, d_G, u1 and u3 (for the static figure).
    """
    L = model.L
    joint = np.array([x, CART_H])
    tip = joint + L * np.array([math.cos(alpha), math.sin(alpha)])
    cog = joint + model.d_G * np.array([math.cos(alpha), math.sin(alpha)])
    art = []
    art.append(ax.add_patch(Rectangle((x - CART_W / 2, 0), CART_W, CART_H, color="0.35")))
    art += ax.plot([joint[0], tip[0]], [joint[1], tip[1]], color="saddlebrown", lw=3)
    art += ax.plot(*cog, "o", color="k", ms=4)
    body = 0.5 * UAV_SPAN * np.array([math.sin(beta), -math.cos(beta)])
    art += ax.plot([tip[0] - body[0], tip[0] + body[0]], [tip[1] - body[1], tip[1] + body[1]], color="tab:blue",
                   lw=4, solid_capstyle="round")
    thrust = force_scale * u1 * np.array([math.cos(beta), math.sin(beta)])
    art.append(_arrow(ax, tuple(tip), thrust, "tab:red"))
    art.append(_arrow(ax, (x, CART_H / 2), (force_scale * 0.1 * u3, 0.0), "tab:green"))
    if labels:
        ax.annotate("", xy=(x, -0.08), xytext=(0, -0.08), arrowprops={"arrowstyle": "->"})
        ax.text(x / 2, -0.14, "x", ha="center")
        ax.text(*(joint + [0.18, 0.05]), r"$\alpha$", fontsize=12)
        ax.plot([joint[0], joint[0] + 0.35], [joint[1], joint[1]], "k:", lw=0.8)
        # L on one side of the rod, d_G as a dimension line on the other (the centre of mass may sit at
        # the rod's middle, where the two labels would otherwise meet)
        along = np.array([math.cos(alpha), math.sin(alpha)])
        normal = np.array([-along[1], along[0]])
        ax.text(*(joint + 0.75 * L * along - 0.1 * normal), "L", fontsize=11, ha="center", va="center")
        a, b = joint + 0.1 * normal, cog + 0.1 * normal
        ax.annotate("", xy=tuple(b), xytext=tuple(a), arrowprops={"arrowstyle": "<->", "lw": 0.8})
        ax.text(*(0.5 * (a + b) + 0.09 * normal), r"$d_G$", fontsize=10, ha="center", va="center")
        ax.text(*(tip + thrust + [0.02, 0.02]), r"$u_1$", color="tab:red", fontsize=11)
        ax.text(x + CART_W / 2 + 0.03, CART_H / 2, r"$u_3$", color="tab:green", fontsize=11, va="center")
        ax.plot([tip[0], tip[0] + 0.3], [tip[1], tip[1]], "k:", lw=0.8)
        ax.text(*(tip + [0.3, 0.03]), r"$\beta$", fontsize=12)
    return art


def _frame_limits(xs: np.ndarray, L: float) -> tuple[tuple[float, float], tuple[float, float]]:
    return (float(xs.min()) - L - 0.4, float(xs.max()) + L + 0.4), (-0.25, L + 0.6)


MAX_FRAMES = 5000
"""Most frames of a GIF (250 s of GIF at 20 fps): every frame is held in memory until the GIF is
written (about 0.3 MB each as a palette image), so a larger count is refused."""
NEEDED = ("t", "x", "alpha", "beta", "u1", "u3")


def read_trajectory(path: Path) -> dict[str, np.ndarray]:
    """The columns of a ``trajectory.csv``, checked: a header naming the needed columns, then at
    least one row, every row complete and numeric, times increasing.

    Raises
    ------
    ConfigError
        One line naming the file and what is wrong (a truncated last row, a missing column, ...).
    """
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read it ({getattr(exc, 'strerror', None) or type(exc).__name__})") from None
    lines = text.splitlines()
    if not lines:
        raise ConfigError(f"{path} is empty: animate a folder written by 'coopctl run'")
    header = [h.strip() for h in lines[0].split(",")]
    missing = [c for c in NEEDED if c not in header]
    if missing:
        raise ConfigError(f"{path}: no column {missing[0]!r} in its header; needed {', '.join(NEEDED)}")
    rows = [line for line in lines[1:] if line.strip()]
    if not rows:
        raise ConfigError(f"{path} has a header and no rows: animate a finished run")
    for i, line in enumerate(rows, start=2):
        if line.count(",") != len(header) - 1:
            raise ConfigError(f"{path}: line {i} has {line.count(',') + 1} values, the header {len(header)} "
                              "(a truncated or edited file; re-run 'coopctl run')")
    try:
        data = np.loadtxt(rows, delimiter=",", ndmin=2)
    except ValueError as exc:
        raise ConfigError(f"{path}: not numeric ({' '.join(str(exc).split())}); re-run 'coopctl run'") from None
    col = {name: data[:, i] for i, name in enumerate(header)}
    if not np.all(np.isfinite(col["t"])) or np.any(np.diff(col["t"]) <= 0):
        raise ConfigError(f"{path}: the t column is not increasing; re-run 'coopctl run'")
    return col


SYSTEM_COLORS = ("tab:red", "tab:green", "tab:blue", "saddlebrown", "0.35", "k", "w")
"""The colours draw_system uses: kept in the GIF palette even if the first frame hardly shows them."""


def _palette(first):
    """A palette image for every frame: the first frame's colours plus swatches of the system's."""
    w, h = first.size
    sample = Image.new("RGB", (w, h + 8 * len(SYSTEM_COLORS)), "white")
    sample.paste(first, (0, 0))
    for k, c in enumerate(SYSTEM_COLORS):
        rgb = tuple(round(255 * v) for v in to_rgb(c))
        sample.paste(Image.new("RGB", (w, 8), rgb), (0, h + 8 * k))
    return sample.quantize(colors=255, method=Image.Quantize.MEDIANCUT)


class _Progress:
    """Frames drawn so far: a tqdm bar on a terminal, else a line on stderr at every tenth.

    Parameters
    ----------
    total
        The number of frames.
    enabled
        False: show nothing.
    """

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.done, self.shown = total, 0, 0
        self.bar = None
        self.lines = enabled and not sys.stderr.isatty()
        if enabled and not self.lines:
            self.bar = tqdm(total=total, desc="animation", unit="frame", leave=False)

    def __enter__(self) -> _Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()

    def update(self) -> None:
        """Count one frame."""
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
        elif self.lines and (10 * self.done // self.total > self.shown or self.done == self.total):
            self.shown = 10 * self.done // self.total
            print(f"animation: {self.done}/{self.total} frames", file=sys.stderr, flush=True)


def _render_frames(exp, col: dict[str, np.ndarray], idx: np.ndarray, title: str, progress: bool) -> list:
    """The GIF's frames as palette images.

    The axes, ticks and ground are drawn once; each frame restores that background and draws only
    the moving system and the title on it (matplotlib's blitting), instead of clearing and redrawing
    the whole figure twice per frame as FuncAnimation with PillowWriter does.  Frames are
    quantized to the first frame's palette as they are made: a third of an RGB frame's memory, and
    no colour flicker between frames.
    """
    fig, ax = plt.subplots(figsize=(7, 4))
    try:
        xlim, ylim = _frame_limits(col["x"], exp.model.L)
        ax.axhline(0, color="k", lw=1)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal")
        # the run's title is drawn once, into the background; only the short time / alpha line
        # changes per frame (text layout and glyph rendering were half of a frame's cost)
        # (two lines: the title above, the time / alpha line below it, so neither is cut)
        ax.set_title(title, fontsize=9, pad=16)
        heading = ax.text(0.5, 1.01, " ", fontsize=9, ha="center", va="bottom", transform=ax.transAxes)
        fig.canvas.draw()
        background = fig.canvas.copy_from_bbox(fig.bbox)
        size = fig.canvas.get_width_height()
        frames: list = []
        palette = None
        with _Progress(len(idx), progress) as bar:
            for i in idx:
                fig.canvas.restore_region(background)
                artists = draw_system(ax, col["x"][i], col["alpha"][i], col["beta"][i], col["u1"][i], col["u3"][i],
                                      exp.model)
                heading.set_text(f"t = {col['t'][i]:5.2f} s   alpha = {col['alpha'][i]:.3f} rad")
                for artist in (*artists, heading):
                    ax.draw_artist(artist)
                # the canvas' RGBA buffer as is (no strided copy of its RGB channels), converted in PIL
                rgb = Image.frombuffer("RGBA", size, fig.canvas.buffer_rgba(), "raw", "RGBA", 0, 1).convert("RGB")
                if palette is None:
                    palette = _palette(rgb)
                frames.append(rgb.quantize(palette=palette, dither=Image.Dither.NONE))
                for artist in artists:
                    artist.remove()
                bar.update()
    finally:
        plt.close(fig)
    return frames


def animate_run(run_dir: str | Path, fps: int = 20, speed: float = 2.0, out: str | Path | None = None,
                progress: bool = False) -> Path:
    """Write ``animation.gif`` of a run folder (``trajectory.csv`` and ``config.toml``).

    The GIF is written to a temporary file and renamed into place, and recorded in the folder's
    coopctl marker, so that a re-run of ``coopctl run`` into the folder replaces it.

    Parameters
    ----------
    run_dir
        A folder written by ``coopctl run``.
    fps
        Frames per second of the GIF, 1 to 100.
    speed
        Simulated seconds per second of the GIF, > 0.
    out
        The GIF's path (default ``run_dir / "animation.gif"``).
    progress
        Show progress on stderr: a tqdm bar on a terminal, else a line at every tenth of the frames.

    Raises
    ------
    ConfigError
        For a bad ``fps`` or ``speed``, more than :data:`MAX_FRAMES` frames, or a missing,
        truncated or malformed ``trajectory.csv`` / ``config.toml``.
    """
    if isinstance(fps, bool) or not isinstance(fps, int) or not 1 <= fps <= 100:
        raise ConfigError(f"fps = {fps!r}: allowed a whole number from 1 to 100")
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
        raise ConfigError(f"speed = {speed!r}: allowed a finite number > 0")
    run_dir = Path(run_dir)
    table_path = run_dir / "trajectory.csv"
    if not table_path.is_file():
        raise ConfigError(f"{table_path} not found: animate a folder written by 'coopctl run'")
    exp = load_experiment(run_dir / "config.toml")
    col = read_trajectory(table_path)
    t = col["t"]
    n_frames = math.floor((t[-1] - t[0]) * fps / speed + 1e-9) + 1
    if n_frames > MAX_FRAMES:
        raise ConfigError(f"the GIF would have {n_frames} frames ({t[-1] - t[0]:g} s x --fps {fps} / --speed "
                          f"{speed:g}), above {MAX_FRAMES}: raise --speed or lower --fps")
    frame_times = t[0] + np.arange(n_frames) * (speed / fps)
    idx = np.searchsorted(t, frame_times).clip(0, len(t) - 1)
    target = Path(out) if out else run_dir / "animation.gif"
    # the resolved run's description (its config.toml, --set included), after the file's title
    frames = _render_frames(exp, col, idx, figure_title(exp), progress)
    try:
        with atomic_path(target) as tmp:
            # GIF frame delays are in hundredths of a second (as matplotlib's PillowWriter writes them)
            frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                           duration=int(1000 / fps), loop=0)
    except OSError as exc:
        raise ConfigError(f"{target}: cannot write the GIF ({exc.strerror or exc})") from None
    if target.parent == run_dir:
        record_file(run_dir, target.name)
    return target
