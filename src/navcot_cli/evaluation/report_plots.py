"""Matplotlib (Agg) plots for `navcot report`: one top-down map per episode, four summary charts.

Speed matters for a whole split (2,349 val_unseen episodes): a `ScanPlotter`
builds one figure per scan with the graph's edges and nodes drawn once, and
for each episode only moves a handful of artists (two paths, start, goal,
success circle, step numbers) and saves. PNGs are returned as bytes so the
caller writes them atomically and embeds the same bytes in the HTML.
"""

from __future__ import annotations

import io

import numpy as np

GT_COLOR = "#2e9e44"
AGENT_COLOR = "#e4572e"
EDGE_COLOR = "#c9c9c9"
NODE_COLOR = "#9a9a9a"
MAX_STEP_LABELS = 30  # more numbered points than this become unreadable anyway


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _canvas_image(fig):
    from PIL import Image

    fig.canvas.draw()
    w, h = fig.canvas.get_width_height(physical=True)
    return Image.frombuffer("RGBA", (w, h), fig.canvas.buffer_rgba(), "raw", "RGBA", 0, 1).convert("RGB")


def _png_quantized(im) -> bytes:
    """A 64-colour palette PNG: ~3x smaller than savefig's RGBA PNG at the same
    speed, which keeps a 2,349-episode page sane."""
    from PIL import Image

    buf = io.BytesIO()
    im.quantize(colors=64, method=Image.Quantize.FASTOCTREE).save(buf, format="PNG")
    return buf.getvalue()


def _png(fig, dpi: int) -> bytes:
    buf = io.BytesIO()
    # No "Software" metadata: same inputs give byte-identical PNGs across runs.
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue()


class ScanPlotter:
    """Top-down (x-y) map of one scan's navigation graph, reused for every episode in it."""

    def __init__(self, graph, dpi: int = 80, size_in: float = 4.4):
        from matplotlib.collections import LineCollection
        from matplotlib.patches import Circle

        plt = _plt()
        self.graph, self.dpi = graph, dpi
        xy = graph.positions[:, :2]  # (N, 2)
        self.fig = fig = plt.figure(figsize=(size_in, size_in), dpi=dpi)
        self.ax = ax = fig.add_axes((0.02, 0.02, 0.96, 0.96))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xticks([])
        ax.set_yticks([])
        segs = [(xy[i], xy[j]) for i, nb in enumerate(graph.neighbors) for j in nb if j > i]
        ax.add_collection(LineCollection(segs, colors=EDGE_COLOR, linewidths=0.6, zorder=1))
        ax.scatter(xy[:, 0], xy[:, 1], s=4, c=NODE_COLOR, zorder=2, linewidths=0)
        self.circle = Circle((0, 0), 3.0, fill=False, ls=":", lw=1.0, ec=GT_COLOR, zorder=3)
        ax.add_patch(self.circle)
        (self.gt_line,) = ax.plot([], [], "-o", color=GT_COLOR, lw=4, ms=5, alpha=0.75, zorder=4, label="ground truth")
        (self.agent_line,) = ax.plot([], [], "--o", color=AGENT_COLOR, lw=2, ms=3.5, zorder=5, label="agent")
        (self.start_pt,) = ax.plot([], [], "s", color="black", ms=9, zorder=6, label="start")
        (self.goal_pt,) = ax.plot([], [], "*", color="gold", mec="black", ms=16, zorder=7, label="goal")
        (self.end_pt,) = ax.plot([], [], "X", color=AGENT_COLOR, mec="black", ms=10, zorder=7, label="agent stop")
        # The legend is most of a draw's cost (text layout): draw it once, keep its pixels,
        # hide it, and paste the pixels onto every episode's map (it sits at a fixed place).
        legend = ax.legend(loc="lower left", fontsize=7, framealpha=0.85, markerscale=0.7)
        im = _canvas_image(fig)
        bb = legend.get_window_extent()
        h = im.size[1]
        self.legend_box = (int(bb.x0), int(h - bb.y1), int(bb.x1) + 1, int(h - bb.y0) + 1)
        self.legend_pixels = im.crop(self.legend_box)
        legend.set_visible(False)
        from PIL import ImageFont

        # Step numbers are drawn onto the raster with PIL: matplotlib's text layout would cost
        # more than the rest of the map.
        self.font = ImageFont.load_default(size=max(8, round(10 * dpi / 90)))

    def render(self, gt_path: list[str], agent_path: list[str], goal_radius: float = 3.0) -> bytes:
        g = self.graph
        gt = g.positions[[g.ix(v) for v in gt_path], :2]
        ag = g.positions[[g.ix(v) for v in agent_path], :2]
        self.gt_line.set_data(gt[:, 0], gt[:, 1])
        self.agent_line.set_data(ag[:, 0], ag[:, 1])
        self.start_pt.set_data([gt[0, 0]], [gt[0, 1]])
        self.goal_pt.set_data([gt[-1, 0]], [gt[-1, 1]])
        self.end_pt.set_data([ag[-1, 0]], [ag[-1, 1]])
        self.circle.set_center((gt[-1, 0], gt[-1, 1]))
        self.circle.set_radius(goal_radius)
        # Zoom to the episode, with the success circle and a margin.
        pts = np.vstack([gt, ag, gt[-1] + goal_radius, gt[-1] - goal_radius])
        lo, hi = pts.min(0), pts.max(0)
        half = max((hi - lo).max() / 2 + 1.5, 4.0)
        mid = (lo + hi) / 2
        self.ax.set_xlim(mid[0] - half, mid[0] + half)
        self.ax.set_ylim(mid[1] - half, mid[1] + half)
        im = _canvas_image(self.fig)
        im.paste(self.legend_pixels, self.legend_box[:2])
        self._step_numbers(im, agent_path)
        return _png_quantized(im)

    def _step_numbers(self, im, agent_path: list[str]) -> None:
        """Number the agent's viewpoints by step (step t = the decision taken on agent_path[t]);
        a viewpoint visited twice gets both numbers, "1,3"."""
        from PIL import ImageDraw

        g = self.graph
        steps_at: dict[str, list[int]] = {}
        for k, vp in enumerate(agent_path):
            steps_at.setdefault(vp, []).append(k)
        spots = list(steps_at.items())[:MAX_STEP_LABELS]
        px = self.ax.transData.transform(g.positions[[g.ix(vp) for vp, _ in spots], :2])  # (S, 2), y up
        draw, h = ImageDraw.Draw(im), im.size[1]
        for (vp, ks), (x, y) in zip(spots, px):
            draw.text((x + 4, h - y - 14), ",".join(map(str, ks)), fill="#8a2a10", font=self.font,
                      stroke_width=2, stroke_fill="white")

    def close(self) -> None:
        _plt().close(self.fig)


def _bar_pair(ax, labels, a, b, counts, names, ylabel):
    x = np.arange(len(labels))
    ax.bar(x - 0.2, a, 0.4, color=GT_COLOR, label=names[0])
    ax.bar(x + 0.2, b, 0.4, color="#3b6fb6", label=names[1])
    ax.set_xticks(x, [f"{l}\nn={c}" for l, c in zip(labels, counts)], fontsize=6)
    ax.set_ylim(0, 1.25)  # headroom for the legend above the bars
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, loc="upper center", ncol=2)


def binned_chart(title: str, xlabel: str, bins: list[dict], dpi: int = 80) -> bytes:
    """Success rate and mean nDTW per bin; bins: [{"label","n","sr","ndtw"}]."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 3.2), layout="constrained")
    _bar_pair(ax, [b["label"] for b in bins], [b["sr"] for b in bins], [b["ndtw"] for b in bins],
              [b["n"] for b in bins], ("SR", "nDTW"), "rate / score")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel, fontsize=8)
    out = _png(fig, dpi)
    plt.close(fig)
    return out


def rate_by_step_chart(title: str, ylabel: str, rows: list[dict], series: list[tuple[str, str]], dpi: int = 80) -> bytes:
    """Rates by step index; rows: [{"step", "n", key: rate, ...}], series: [(key, legend label)]."""
    plt = _plt()
    # Wider with more steps so the "n=" labels under the bars do not run into each other.
    fig, ax = plt.subplots(figsize=(max(5.2, 0.42 * len(rows)), 3.2), layout="constrained")
    x = np.arange(len(rows))
    width = 0.8 / max(len(series), 1)
    colors = [AGENT_COLOR, "#3b6fb6", GT_COLOR]
    for k, (key, name) in enumerate(series):
        vals = [r.get(key) if r.get(key) is not None else 0.0 for r in rows]
        ax.bar(x + (k - (len(series) - 1) / 2) * width, vals, width, color=colors[k % 3], label=name)
    ax.set_xticks(x, [f"{r['step']}\nn={r['n']}" for r in rows], fontsize=6)
    ax.set_ylim(0, 1.25)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.set_xlabel("step", fontsize=8)
    ax.set_title(title, fontsize=10)
    if rows:
        ax.legend(fontsize=7, loc="upper center", ncol=len(series))
    else:
        ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
    out = _png(fig, dpi)
    plt.close(fig)
    return out
