"""Chapter 7's thesis items (notebooks 01 and 02): for each table and figure, what
decides its status, the verdict that states the numbers, and the call that saves it.

Each function reads the thesis's values from :mod:`thesis_lib.results.registry`, saves
through :mod:`thesis_lib.results.artefacts` and returns what it made. ``scaled_down`` is
the run's label when it is smaller than the thesis's (the quick budget), and None
at the thesis's scale; a scaled-down run is never "reproduced".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from thesis_lib.experiments.claims import Claim, claim_values, describe
from thesis_lib.networks import CNNCompressor
from thesis_lib.results import artefacts
from thesis_lib.results.plots.architecture import architecture_diagram
from thesis_lib.results.plots.controller import figure_7_4
from thesis_lib.results.plots.evolution import feature_scatter, fitness_by_mutation
from thesis_lib.results.registry import item
from thesis_lib.results.tables import architecture, neuroevolution_hyperparameters, seed_spread

THESIS_CNN_PARAMETERS = 993
"""Table 7.1's total."""


def save_compressor_architecture(results: Path) -> tuple[pd.DataFrame, Any]:
    """Table 7.1 (reproduced when the traced network has 993 parameters) and Figure 7.1
    (regenerated: a diagram drawn from the traced model)."""
    table = architecture(CNNCompressor())
    total = int(sum(p for p in table["Parameters"] if p != "-"))
    same = total == THESIS_CNN_PARAMETERS
    artefacts.save_table(
        "Table 7.1",
        table,
        results,
        status="reproduced" if same else "differs",
        verdict=f"Every layer's shapes and parameter counts match Table 7.1 ({total} parameters "
        "in total)."
        if same
        else f"The traced network has {total} parameters, not the thesis's "
        f"{THESIS_CNN_PARAMETERS}.",
        values={"total_parameters": total},
    )
    fig = architecture_diagram()
    artefacts.save_figure(
        "Figure 7.1",
        fig,
        results,
        status="regenerated",
        verdict="Diagram drawn from the traced model (layer types, filter sizes, output shapes); "
        "the thesis's figure is a drawing of the same architecture, not a measurement.",
    )
    return table, fig


def save_table_4_1(
    hp: Any, mutation_probabilities: Sequence[float], budget: str, results: Path
) -> pd.DataFrame:
    """Table 4.1 is regenerated: the thesis's table names the hyperparameters, no values."""
    best = item("Figure 7.2").thesis_values["best_mutpb"]
    table = neuroevolution_hyperparameters(hp.replace(mutation_probability=best))
    table.iloc[6, -1] = ", ".join(f"{p:.2f}" for p in mutation_probabilities) + " (swept)"
    artefacts.save_table(
        "Table 4.1",
        table,
        results,
        status="regenerated",
        verdict="Table 4.1's hyperparameters with the values this run used "
        f"({budget} budget: population {hp.population_size}, {hp.generations} generations); the "
        "thesis table lists no values, and the initial genes were uniform in [-1.5, 1.5] as in "
        "the published code rather than Gaussian.",
    )
    return table


def save_figure_7_2(
    sweeps: Mapping[int, Mapping[float, Any]],
    summary: pd.DataFrame,
    seed: int,
    ceiling: float,
    results: Path,
    scaled_down: str | None,
    note: str = "",
    key: str = "Figure 7.2",
) -> Any:
    """Figure 7.2 (or ``key``, e.g. its TORCS twin) from the mutation sweeps by seed (:func:`thesis_lib.results.tables.sweep_summary`).

    At the thesis's scale it is reproduced when the best run of ``seed`` reaches
    1.25 (the thesis reports 1.30); the verdict also gives the seeds' spread at the
    thesis's best α3, the fitness ceiling and whether the late mean fitness falls
    with the mutation probability (Section 7.7). ``note`` is appended (e.g. that the
    images were synthetic stand-ins).
    """
    thesis = item(key).thesis_values
    thesis_best, thesis_mutpb = thesis["best_fitness"], thesis["best_mutpb"]
    seeds = list(sweeps)
    frames = {p: [sweeps[s][p].logbook_frame() for s in seeds] for p in sweeps[seeds[0]]}
    fig = fitness_by_mutation(frames, thesis_best=thesis_best, ceiling=ceiling, title=key)
    runs = sweeps[seed]
    best_mutpb = max(runs, key=lambda p: runs[p].best_fitness)
    best = runs[best_mutpb]
    values: dict[str, Any] = {"best_fitness": best.best_fitness, "best_mutpb": best_mutpb}
    if scaled_down is None:
        tail = max(1, len(frames[best_mutpb][0]) // 5)
        late_mean = {
            p: np.mean([f["mean"].iloc[-tail:].mean() for f in fs]) for p, fs in frames.items()
        }
        trend = np.corrcoef(list(late_mean), list(late_mean.values()))[0, 1]
        row = seed_spread(summary).set_index("mutation probability").loc[thesis_mutpb]
        status = "reproduced" if best.best_fitness >= 1.25 else "differs"
        values.update(
            {
                "seeds": len(seeds),
                "seed_mean_best": float(row["mean best"]),
                "seed_sd": float(row["sd"]),
            }
        )
        verdict = (
            f"Best fitness {best.best_fitness:.3f} (mutation probability {best_mutpb:.2f}, seed "
            f"{seed}) vs the thesis's {thesis_best:.2f} ({thesis_mutpb:.2f}); over {len(seeds)} "
            f"seeds the best fitness at {thesis_mutpb:.2f} was {row['mean best']:.3f} ± "
            f"{row['sd']:.3f} (lowest {row['lowest']:.3f}, highest {row['highest']:.3f}). The "
            f"published objective does not seem to allow {thesis_best:.2f} (the best arrangement "
            f"of non-negative unit vectors we found scores {ceiling:.2f}; the run reaches "
            f"{best.best_fitness / ceiling:.0%} of that); late-generation mean fitness "
            f"{'falls' if trend < 0 else 'does not fall'} with the mutation probability "
            f"(correlation {trend:+.2f}), {'matching' if trend < 0 else 'unlike'} Section 7.7's "
            "observation."
        )
    else:
        status = "differs"
        verdict = (
            f"{scaled_down}, not a reproduction: best fitness {best.best_fitness:.3f} at mutation "
            f"probability {best_mutpb:.2f} vs the thesis's {thesis_best:.2f} after 100 "
            f"generations of 100 (and an estimated ceiling of {ceiling:.2f} for any network "
            "under the published objective)."
        )
    verdict += f" {note}" if note else ""
    artefacts.save_figure(key, fig, results, status=status, verdict=verdict, values=values)
    return fig


def save_figure_7_3(
    best: Any,
    objective: Any,
    labels: Sequence[int],
    mutation_probability: float,
    results: Path,
    scaled_down: str | None,
    key: str = "Figure 7.3",
) -> tuple[Any, str]:
    """Figure 7.3 (or ``key``): the best individual's features at a few generations. Reproduced when,
    at the thesis's scale, both the fitness and the mean pairwise feature distance
    grow from the first shown generation to the last ("progressively become better
    separated")."""
    generations = len(best.generation_best) - 1
    shown = sorted({0, generations // 10, generations // 3, generations})
    features = {g: objective.features(best.generation_best[g]) for g in shown}
    fitness_at = {g: float(best.generation_best_fitness[g]) for g in shown}
    fig = feature_scatter(
        features,
        labels=labels,
        fitness_by_generation=fitness_at,
        title=f"{key} (mutation probability {mutation_probability:.2f})",
    )
    spread = {
        g: float(np.mean(np.linalg.norm(f[:, None] - f[None], axis=-1)))
        for g, f in features.items()
    }
    first, last = shown[0], shown[-1]
    separated = fitness_at[last] > fitness_at[first] and spread[last] > spread[first]
    verdict = (
        f"Generation {first} -> {last}: fitness {fitness_at[first]:.3f} -> {fitness_at[last]:.3f}, "
        f"mean pairwise feature distance {spread[first]:.3f} -> {spread[last]:.3f}; the features "
        f"{'spread out' if separated else 'do not spread out'} as in the thesis"
        + ("." if scaled_down is None else f" ({scaled_down}).")
    )
    status = "reproduced" if separated and scaled_down is None else "differs"
    values = {
        "generations_shown": shown,
        "fitness": [fitness_at[g] for g in shown],
        "mean_feature_distance": [spread[g] for g in shown],
    }
    artefacts.save_figure(key, fig, results, status=status, verdict=verdict, values=values)
    return fig, verdict


def save_figure_7_4(
    runs: Mapping[tuple[float, int], Any],
    driver_fitness: float,
    threshold: float,
    results: Path,
    scaled_down: str | None,
    key: str = "Figure 7.4",
) -> tuple[Any, str]:
    """Figure 7.4 (or ``key``): the RNN controller's fitness per generation for each (α3, α1).

    The verdict gives the absolute scale (the best configuration's share of the built-in
    driver's fitness on the same world: the thesis's own best values exceed what a
    strict 10 km/h limit allows, so the driver is the yardstick) and tests each of
    Section 7.6.2's claims (:func:`figure_7_4_claims`). At the thesis's scale it is
    reproduced when the best configuration is one of the thesis's two best (0.20/10 or
    0.02/2), reaches 80 % of the driver, and every claim the runs can test holds (at least
    one). A run of the whole grid at the thesis's budget can test all six; a grid of
    fewer configurations (the TORCS notebook's) only those about the ones it ran.
    """
    thesis = item(key).thesis_values
    thesis_best = {
        key: thesis[f"mutpb={key[0]:.2f},tournament={key[1]}"]["best"]
        for key in runs
        if "best" in thesis.get(f"mutpb={key[0]:.2f},tournament={key[1]}", {})
    }
    frames = {key: r.logbook_frame() for key, r in runs.items()}
    fig = figure_7_4(
        frames, thesis_best if scaled_down is None else None, driver_fitness, threshold, title=key
    )
    best_key = max(runs, key=lambda k: runs[k].best_fitness)
    best = runs[best_key].best_fitness
    ratio = best / driver_fitness
    claims = figure_7_4_claims(frames, threshold, scaled_down)
    if scaled_down is None:
        top = thesis_best.get((0.20, 10))
        scale_ok = best_key in ((0.20, 10), (0.02, 2)) and ratio >= 0.8
        tested = [c.holds for c in claims if c.holds is not None]
        status = "reproduced" if scale_ok and tested and all(tested) else "differs"
        verdict = (
            f"Best {best:.1f} with mutpb {best_key[0]:.2f}/tournament {best_key[1]} ({ratio:.0%} "
            f"of the built-in driver's {driver_fitness:.1f}); the thesis's {top} (0.20/10) "
            "exceeds what a strict 10 km/h limit allows in 99 s (~277), so values are compared "
            f"with the driver, not with {top}."
        )
    else:
        status = "differs"
        verdict = (
            f"{scaled_down}, not a reproduction: best {best:.1f} ({best_key[0]:.2f}/"
            f"{best_key[1]}), {ratio:.0%} of the built-in driver under the same short episode."
        )
    verdict += f" Section 7.6.2's claims: {describe(claims)}"
    values = {
        "best": best,
        "best_configuration": f"{best_key[0]:.2f}/{best_key[1]}",
        "driver": driver_fitness,
        **{f"best {a:.2f}/{t}": r.best_fitness for (a, t), r in sorted(runs.items())},
        **claim_values(claims),
    }
    artefacts.save_figure(key, fig, results, status=status, verdict=verdict, values=values)
    return fig, verdict


GRID = ((0.02, 2), (0.02, 10), (0.20, 2), (0.20, 10))
"""Section 7.6.2's configurations (mutation probability α3, tournament size α1)."""
COLLAPSE_SHARE = 0.5
"""0.20/2 "collapsed for good" when its generation maximum fell below this share of its
best and never rose above it again (the thesis's fell to 78.7 of 308.3, 26 %)."""
NEAR_MAX_SHARE = 0.9
"""A population mean "approaches" its maximum when it is within 10 % of it."""


def _label(key: tuple[float, int]) -> str:
    return f"{key[0]:.2f}/{key[1]}"


def _first_above(frame: pd.DataFrame, level: float) -> int | None:
    hits = np.flatnonzero(frame["max"].to_numpy() >= level)
    return int(hits[0]) if len(hits) else None


def _claim_early_threshold(
    frames: Mapping[tuple[float, int], pd.DataFrame], threshold: float, within: int
) -> Claim:
    statement = f"every configuration passed 250 within {within} generations" + (
        f" (here {threshold:.1f}, 250 scaled to this race)" if threshold != 250 else ""
    )
    firsts = {k: _first_above(f, threshold) for k, f in frames.items()}
    numbers = ", ".join(
        f"{_label(k)} {'not reached' if g is None else f'generation {g}'}"
        for k, g in sorted(firsts.items())
    )
    late = [k for k, g in firsts.items() if g is None or g > within]
    if any(len(frames[k]) > within for k in late):
        return Claim("passed_threshold_early", statement, False, numbers)
    if late:
        return Claim(
            "passed_threshold_early",
            statement,
            None,
            f"{numbers}; a run shorter than {within + 1} generations has not reached it yet",
        )
    missing = [k for k in GRID if k not in frames]
    if missing:
        return Claim("passed_threshold_early", statement, None, f"{numbers}; not every one ran")
    return Claim("passed_threshold_early", statement, True, numbers)


def _claim_ranks(frames: Mapping[tuple[float, int], pd.DataFrame], why_not: str | None):
    bests = {k: float(f["max"].max()) for k, f in frames.items()}
    ranking = sorted(bests, key=bests.get, reverse=True)
    numbers = ", ".join(f"{_label(k)} {bests[k]:.1f}" for k in ranking)
    if why_not is None and set(GRID) - set(frames):
        why_not = "not every configuration ran"
    out = []
    for rank, (name, key, text) in enumerate(
        (
            ("best_020_10", (0.20, 10), "0.20/10 found the best controller (thesis 330.7)"),
            ("second_002_2", (0.02, 2), "0.02/2 found the second best (thesis 319.7)"),
        )
    ):
        if why_not is not None:
            out.append(Claim(name, text, None, f"{numbers}; {why_not}"))
        else:
            out.append(Claim(name, text, ranking[rank] == key, numbers))
    return out


def _claim_early_near_best(frame: pd.DataFrame | None, values: Mapping[str, Any]) -> Claim:
    near, generation, best = values["near_best"], values["near_best_generation"], values["best"]
    share = near / best
    statement = (
        f"0.20/10 came within {1 - share:.1%} of its best by generation {generation} "
        f"({near} of {best})"
    )
    if frame is None:
        return Claim("early_near_best_020_10", statement, None, "0.20/10 did not run")
    if len(frame) <= generation:
        return Claim(
            "early_near_best_020_10",
            statement,
            None,
            f"the run has {len(frame) - 1} generations, fewer than {generation}",
        )
    early, best_run = float(frame["max"].iloc[: generation + 1].max()), float(frame["max"].max())
    return Claim(
        "early_near_best_020_10",
        statement,
        early >= share * best_run,
        f"{early:.1f} by generation {generation}, {early / best_run:.1%} of its best {best_run:.1f}",
    )


def _claim_collapse(frame: pd.DataFrame | None, values: Mapping[str, Any]) -> Claim:
    statement = (
        f"0.20/2 collapsed for good (thesis: {values['best']} at generation "
        f"{values['best_generation']}, then {values['collapsed_max']} at generation "
        f"{values['collapse_generation']} and never higher; here: below {COLLAPSE_SHARE:.0%} "
        "of its best to the last generation)"
    )
    if frame is None:
        return Claim("collapse_020_2", statement, None, "0.20/2 did not run")
    if len(frame) <= values["collapse_generation"]:
        return Claim(
            "collapse_020_2",
            statement,
            None,
            f"the run has {len(frame) - 1} generations; the thesis's collapse came at "
            f"generation {values['collapse_generation']}",
        )
    maxima = frame["max"].to_numpy(dtype=float)
    top = int(np.argmax(maxima))
    low = np.flatnonzero(maxima[top:] < COLLAPSE_SHARE * maxima[top])
    if not len(low):
        after = maxima[top:].min()
        return Claim(
            "collapse_020_2",
            statement,
            False,
            f"best {maxima[top]:.1f} at generation {top}; its maximum never fell below "
            f"{after:.1f} ({after / maxima[top]:.0%}) after it",
        )
    fell = top + int(low[0])
    stays = bool(np.all(maxima[fell:] < COLLAPSE_SHARE * maxima[top]))
    return Claim(
        "collapse_020_2",
        statement,
        stays,
        f"best {maxima[top]:.1f} at generation {top}, {maxima[fell]:.1f} at generation {fell}, "
        f"{maxima[fell:].max():.1f} at most afterwards, final {maxima[-1]:.1f}",
    )


def _claim_mean_far(frame: pd.DataFrame | None, why_not: str | None) -> Claim:
    statement = (
        "the 0.02/10 average never approached its maximum (here: never within "
        f"{1 - NEAR_MAX_SHARE:.0%} of it)"
    )
    if frame is None:
        return Claim("mean_far_002_10", statement, None, "0.02/10 did not run")
    maxima, means = frame["max"].to_numpy(dtype=float), frame["mean"].to_numpy(dtype=float)
    gap = (maxima - means) / np.maximum(np.abs(maxima), 1e-12)  # the mean's shortfall, as a share
    closest = int(np.argmin(gap))
    numbers = (
        f"closest at generation {closest}: mean {means[closest]:.1f}, max {maxima[closest]:.1f}"
    )
    if why_not is not None:
        return Claim("mean_far_002_10", statement, None, f"{numbers}; {why_not}")
    return Claim("mean_far_002_10", statement, bool(gap.min() > 1 - NEAR_MAX_SHARE), numbers)


def figure_7_4_claims(
    frames: Mapping[tuple[float, int], pd.DataFrame], threshold: float, scaled_down: str | None
) -> list[Claim]:
    """Section 7.6.2's and 7.7's claims about Figure 7.4, tested on the runs' logbooks
    (``frames[(α3, α1)]`` with a generation's ``max`` and ``mean`` per row):

    * every configuration passed 250 (``threshold``: 250 scaled to a shorter race)
      within 10 generations;
    * 0.20/10 found the best controller and 0.02/2 the second best;
    * 0.20/10 came within 0.2 % of its best by generation 12 (330.1 of 330.7);
    * 0.20/2 collapsed for good (its maximum below :data:`COLLAPSE_SHARE` of its best
      from some generation on to the last);
    * the 0.02/10 average never approached its maximum (never within 10 %).

    A claim this run cannot test says why: a configuration that did not run, a run
    shorter than the generation the claim names, or (for the ranking and "never", with
    ``scaled_down`` set) a budget too small for them to mean anything: the thesis's
    ranking and its "never" rest on 100 generations of 96 controllers.
    """
    values = item("Figure 7.4").thesis_values
    small = (
        None if scaled_down is None else f"{scaled_down}: too small a budget to rank or say never"
    )
    within = values["all"]["within_generations"]
    return [
        _claim_early_threshold(frames, threshold, within),
        *_claim_ranks(frames, small),
        _claim_early_near_best(frames.get((0.20, 10)), values["mutpb=0.20,tournament=10"]),
        _claim_collapse(frames.get((0.20, 2)), values["mutpb=0.20,tournament=2"]),
        _claim_mean_far(frames.get((0.02, 10)), small),
    ]
