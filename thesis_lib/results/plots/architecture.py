"""Figure 7.1: the CNN compressor's architecture, drawn from the model itself.

The boxes and their shapes come from :func:`thesis_lib.results.tables.architecture`
(forward hooks on the real :class:`~thesis_lib.networks.CNNCompressor`), so
the diagram cannot drift from the code.
"""

from __future__ import annotations

import ast

import matplotlib.pyplot as plt
from matplotlib.figure import Figure
from matplotlib.patches import FancyBboxPatch
from torch import nn

from thesis_lib.networks import CNNCompressor
from thesis_lib.results.tables import architecture

_COLOURS = {"Convolutional": "#8ecae6", "ReLU": "#ffb703", "Max Pooling": "#90be6d"}


def architecture_diagram(model: nn.Module | None = None, title: str = "Figure 7.1") -> Figure:
    """Figure 7.1: one box per layer (type, filter width, filters, output shape).

    Box height grows with the spatial size of the layer's output, so the
    compression from a 64x64 image to 3 features is visible at a glance.
    """
    table = architecture(model if model is not None else CNNCompressor())
    shapes = [ast.literal_eval(s) for s in table["Input"][:1]] + [
        ast.literal_eval(s) for s in table["Output"]
    ]
    labels = ["Input image"] + list(table["Layer"])
    n = len(labels)
    fig, ax = plt.subplots(figsize=(1.25 * n + 1, 4.2))
    widest = max(s[-1] for s in shapes)
    for k, (label, shape) in enumerate(zip(labels, shapes)):
        kind = next((key for key in _COLOURS if label.startswith(key)), "Input")
        height = 0.6 + 2.4 * shape[-1] / widest
        x = k * 1.25
        box = FancyBboxPatch(
            (x, -height / 2),
            1.0,
            height,
            boxstyle="round,pad=0.02",
            facecolor=_COLOURS.get(kind, "#dddddd"),
            edgecolor="black",
            lw=0.8,
        )
        ax.add_patch(box)
        detail = ""
        if k > 0:
            row = table.iloc[k - 1]
            if row["Filter Width"] != "-":
                detail = f"\n{row['Filter Width']}x{row['Filter Width']}"
                if row["Filters"] != "-":
                    detail += f", {row['Filters']} filters\n{row['Parameters']} params"
        ax.text(
            x + 0.5,
            height / 2 + 0.12,
            label.replace(" ", "\n", 1),
            ha="center",
            va="bottom",
            fontsize=7.5,
        )
        ax.text(
            x + 0.5,
            0,
            "x".join(str(d) for d in shape) + detail,
            ha="center",
            va="center",
            fontsize=6.5,
        )
        if k < n - 1:
            ax.annotate(
                "",
                xy=(x + 1.25, 0),
                xytext=(x + 1.0, 0),
                arrowprops={"arrowstyle": "->", "lw": 0.8},
            )
    ax.set_xlim(-0.2, n * 1.25)
    ax.set_ylim(-2.0, 2.6)
    ax.axis("off")
    total = sum(int(p) for p in table["Parameters"] if p != "-")
    ax.set_title(
        f"{title}: CNN compressor, 64x64 grayscale image -> 3 features ({total} parameters)",
        fontsize=10,
    )
    fig.tight_layout()
    return fig
