"""Chapter 8's thesis items: for each table and figure, what decides its status, the
verdict that states the numbers, and the call that saves it.

Notebook 03 calls one function per item (or per pair drawn from the same runs);
each reads the thesis's values from :mod:`thesis_lib.results.registry`, saves through
:mod:`thesis_lib.results.artefacts`, and returns what it made so the notebook can show it.

``scaled_down`` is the run's label when the run is smaller than the thesis's (the
quick budget, or ``iteration_scale`` < 1), and None at the thesis's own scale.
A scaled-down run can only show the pipeline, so its items are never
"reproduced": they say "differs" and why.

``wiring`` names the Q-network wiring of the run an item comes from: ``"thesis"``
(Table 8.2, the default) saves the item under its thesis number, ``"published"`` (the
2016 code's Dense 256 output bypassing the ReLU) under its twin, e.g. ``"Table 8.5
(2016 wiring)"`` (:func:`thesis_lib.results.registry.wiring_key`), judged by the same
rule against the same thesis numbers. :func:`save_run_items` saves every item of one
run of the loop.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from thesis_lib.common.flat_params import parameter_count
from thesis_lib.experiments.chapter8 import (
    SWEEP_LEARNING_RATES,
    batch_mode_name,
    beats_random,
    figure_8_6_claims,
    overfitting_pattern,
    sweep_name,
    table_8_5_claims,
    with_dropout_name,
)
from thesis_lib.experiments.claims import all_hold, claim_values, describe_beside
from thesis_lib.networks import QNetwork
from thesis_lib.rcnfq.history import FitHistory
from thesis_lib.rcnfq.online import OnlineConfig, OnlineRun, SideFit
from thesis_lib.rcnfq.summaries import curve_roughness, episode_mean_q, experience_q_summary
from thesis_lib.results import artefacts
from thesis_lib.results.plots import rcnfq as plots
from thesis_lib.results.registry import item, thesis_q_frame, wiring_key
from thesis_lib.results.tables import (
    architecture,
    q_network_summary,
    table_4_2,
    table_8_3,
    table_8_4,
    table_8_5,
)


def _prefix(scaled_down: str | None, detail: str = "") -> str:
    if scaled_down is None:
        return ""
    return f"{scaled_down}{' (' + detail + ')' if detail else ''}: "


def _mark_wiring(fig: Any, wiring: str) -> Any:
    """Say on a figure of the 2016 wiring's run which network made it."""
    if wiring == "published":
        fig.text(
            0.995,
            0.005,
            "2016 code's wiring: no ReLU after Dense 256",
            ha="right",
            va="bottom",
            fontsize=8,
            color="tab:red",
        )
    return fig


def save_networks(results: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Tables 8.1 and 8.2: reproduced when the parameter counts equal the thesis's."""
    q_net = QNetwork()
    trunk, total = parameter_count(q_net.trunk), parameter_count(q_net)
    t81, t82 = architecture(q_net), q_network_summary(q_net)
    for key, table, kit, field, what in (
        ("Table 8.1", t81, trunk, "trunk_parameters", "trunk"),
        ("Table 8.2", t82, total, "total_parameters", "Q-network"),
    ):
        thesis = item(key).thesis_values[field]
        same = kit == thesis
        artefacts.save_table(
            key,
            table,
            results,
            status="reproduced" if same else "differs",
            verdict=f"The kit's {what} has {kit} parameters"
            + (f", as {key}." if same else f"; {key} has {thesis}."),
            values={field: kit},
        )
    return t81, t82


def save_table_8_2_2016(results: Path) -> pd.DataFrame:
    """Table 8.2 (2016 wiring): the 2016 code's Q-network, whose dropout after Dense 256
    takes the Dense output directly. It has Table 8.2's parameters but no activation
    there, so Q(s, a) = w·(W_s φ(s) + W_a e_a + b) + c = h(s) + c_a: the greedy action
    argmax_a c_a is the same in every state."""
    key = wiring_key("Table 8.2", "published")
    q_net = QNetwork(wiring="published")
    table, total = q_network_summary(q_net), parameter_count(q_net)
    thesis = item(key).thesis_values["total_parameters"]
    artefacts.save_table(
        key,
        table,
        results,
        status="differs",
        verdict=f"The 2016 code's Q-network has {total} parameters (Table 8.2: {thesis}) but no "
        "activation after Dense 256, where Table 8.2 prints one: the head is linear, so "
        "Q(s, a) = h(s) + c_a and the greedy action is the same in every state.",
        values={"total_parameters": total},
    )
    return table


def save_table_4_2(config: OnlineConfig, results: Path) -> pd.DataFrame:
    """Table 4.2 is regenerated: the thesis's table lists symbols and meanings, no values."""
    table = table_4_2(config.fit_hyperparameters(0), config, include_kit_settings=True)
    artefacts.save_table(
        "Table 4.2",
        table,
        results,
        status="regenerated",
        verdict="The thesis's Table 4.2 lists the eight symbols and what they mean, no values. "
        "The values here are this run's (batch 1): γ = 0.99 comes from the 2016 code and "
        "α_samples = 128 is Keras's default batch size, the kit's assumption; neither is "
        "printed in the thesis.",
    )
    return table


def save_figure_8_1(
    history: FitHistory, results: Path, scaled_down: str | None, wiring: str = "thesis"
) -> Any:
    """Figure 8.1 (batch 1): regenerated at the thesis's scale; the thesis prints no number."""
    key = wiring_key("Figure 8.1", wiring)
    thesis = item(key).thesis_values
    fig = _mark_wiring(plots.figure_8_1(history), wiring)
    h = history
    if scaled_down is not None:
        verdict = (
            f"{_prefix(scaled_down, f'{h.iterations_done} iterations on {h.n_train} tuples')}"
            "shows the shape of a batch-1 fit only; the thesis's figure needs budget='thesis' "
            f"({thesis['iterations']} iterations on 4500 tuples)."
        )
    else:
        verdict = (
            f"Batch 1 on the simulated robot ({h.iterations_done} iterations on {h.n_train} "
            f"training tuples, Q̂ every {thesis['target_update_every']}): lowest validation loss "
            f"{h.best_validation_loss:.3f} at iteration {h.best_iteration}, first "
            f"{h.validation_loss[0]:.3f}, last {h.validation_loss[-1]:.3f}; the thesis prints no "
            "number for this figure, compare the shapes."
        )
    status = "differs" if scaled_down is not None else "regenerated"
    artefacts.save_figure(key, fig, results, status=status, verdict=verdict, values=_fit_values(h))
    return fig


def _fit_values(history: FitHistory, prefix: str = "") -> dict[str, Any]:
    """A fit's key numbers for the report: its best validation loss and where, and the
    first and last training and validation losses."""
    h = history
    return {
        f"{prefix}best_validation_loss": h.best_validation_loss,
        f"{prefix}best_iteration": h.best_iteration,
        f"{prefix}iterations": h.iterations_done,
        f"{prefix}train_loss_first_last": [h.train_loss[0], h.train_loss[-1]]
        if h.train_loss
        else [],
        f"{prefix}validation_loss_first_last": (
            [h.validation_loss[0], h.validation_loss[-1]] if h.validation_loss else []
        ),
    }


def save_sweep(
    sweep: dict[tuple[float, bool], FitHistory],
    results: Path,
    scaled_down: str | None,
    wiring: str = "thesis",
) -> tuple[pd.DataFrame, Any]:
    """Table 8.3 and Figure 8.2: the learning-rate x batch-mode sweep on batch 2.

    Table 8.3 always differs (the loss scale follows the simulated robot's rewards);
    its verdict gives both spreads and both best settings. Figure 8.2 is regenerated
    at the thesis's scale.
    """
    key83, key82 = wiring_key("Table 8.3", wiring), wiring_key("Figure 8.2", wiring)
    table = table_8_3(sweep)
    kit = table[["kit full-batch", "kit mini-batch"]].to_numpy(dtype=float)
    thesis = item(key83).thesis_values
    thesis_cells = {
        (lr, mode == "full_batch"): loss
        for mode in ("full_batch", "mini_batch")
        for lr, loss in thesis[mode].items()
    }
    best = min(sweep, key=lambda k: sweep[k].best_validation_loss)
    thesis_best = min(thesis_cells, key=thesis_cells.get)

    def named(setting: tuple[float, bool]) -> str:
        return f"η = {setting[0]:g} {'full' if setting[1] else 'mini'} batch"

    any_fit = next(iter(sweep.values()))
    lo, hi = np.nanmin(kit), np.nanmax(kit)
    t_lo, t_hi = min(thesis_cells.values()), max(thesis_cells.values())
    spans = (
        f"the kit's best validation losses span {lo:.3f}-{hi:.3f} ({hi / lo - 1:.0%} apart), the "
        f"thesis's {t_lo:.2f}-{t_hi:.2f} ({t_hi / t_lo - 1:.0%} apart); best: kit {named(best)}, "
        f"thesis {named(thesis_best)}"
    )
    detail = f"{any_fit.iterations_done} iterations on {any_fit.n_train} tuples"
    verdict83 = f"{_prefix(scaled_down, detail)}{spans}. " + (
        "A thesis-budget run is needed even for the ranking."
        if scaled_down is not None
        else "The loss scale follows the simulated robot's rewards, so the values differ."
    )
    best_losses = {
        f"{'full' if full else 'mini'} {lr:g}": sweep[(lr, full)].best_validation_loss
        for lr, full in sorted(sweep)
    }
    artefacts.save_table(
        key83, table, results, status="differs", verdict=verdict83, values=best_losses
    )
    fig = _mark_wiring(plots.figure_8_2(sweep), wiring)
    if scaled_down is not None:
        verdict82 = (
            f"{_prefix(scaled_down)}a handful of iterations per panel, too short to show the "
            "thesis's smoother curves at low η."
        )
    else:
        verdict82 = (
            f"The {len(sweep)} learning curves regenerated on the simulated robot's batch 2 "
            f"({detail} each, Q̂ every {any_fit.hyperparameters['target_update_every']})."
        )
    smoothness, smooth_values = smoothest_curve(sweep)
    # The loss scale follows the simulated rewards, so the testable claim is the ranking.
    holds = smooth_values["claim smoothest_at_2.5e-5"] == "holds"
    status = "reproduced" if scaled_down is None and holds else "differs"
    artefacts.save_figure(
        key82,
        fig,
        results,
        status=status,
        verdict=f"{verdict82} {smoothness}",
        values={"iterations": any_fit.iterations_done, **best_losses, **smooth_values},
    )
    return table, fig


def smoothest_curve(sweep: dict[tuple[float, bool], FitHistory]) -> tuple[str, dict[str, Any]]:
    """Figure 8.2 against Section 8.3.2's sentence: which η gives the smoothest validation
    curve (:func:`curve_roughness`; thesis 2.5e-5), and where the 2.5e-5 curves stand at the
    thesis's epoch 396 (thesis 1.07; the kit's loss scale follows its simulated rewards)."""
    thesis = item("Figure 8.2").thesis_values
    rough = {k: curve_roughness(h.validation_loss) for k, h in sweep.items()}
    lr, full = min(rough, key=lambda k: (np.nan_to_num(rough[k], nan=np.inf), k))
    holds = lr == thesis["smoothest_learning_rate"]
    epoch = thesis["epoch"]
    at_epoch = {
        f"{'full' if f else 'mini'} batch": h.validation_loss[epoch - 1]
        for (rate, f), h in sorted(sweep.items())
        if rate == thesis["smoothest_learning_rate"] and len(h.validation_loss) >= epoch
    }
    where = ", ".join(f"{mode} {loss:.3f}" for mode, loss in at_epoch.items()) or "not reached"
    text = (
        f"Smoothest curve (least mean change per iteration over its mean): η = {lr:g} "
        f"{'full' if full else 'mini'} batch, thesis η = {thesis['smoothest_learning_rate']:g} "
        f"({'holds' if holds else 'does not hold'}). The η = "
        f"{thesis['smoothest_learning_rate']:g} curves at iteration {epoch}: {where} "
        f"(thesis {thesis['validation_loss']:.2f} at epoch {epoch})."
    )
    values = {
        "smoothest": f"{lr:g} {'full' if full else 'mini'}",
        "claim smoothest_at_2.5e-5": "holds" if holds else "does not hold",
        **{f"loss at {epoch} {mode}": loss for mode, loss in at_epoch.items()},
    }
    return text, values


def sweep_histories(side_histories: dict[str, FitHistory]) -> dict[tuple[float, bool], FitHistory]:
    """The sweep's histories keyed by (learning rate, full batch)."""
    return {
        (lr, full): side_histories[sweep_name(lr, full)]
        for lr in SWEEP_LEARNING_RATES
        for full in (True, False)
    }


def batch_mode_histories(run: OnlineRun) -> dict[str, tuple[list[FitHistory], list[FitHistory]]]:
    """Figures 8.3 and 8.4's fits, ``{key: (full-batch fits, mini-batch fits)}``, each list
    seed 0 first (the loop's own fit or ``other_batch_mode_<2|3>``), then the side fits
    of :func:`~thesis_lib.experiments.chapter8.batch_mode_name` the run made."""
    side = run.side_histories
    pairs = {}
    for key, k in (("Figure 8.3", 1), ("Figure 8.4", 2)):
        kept_full = run.config.fit_hyperparameters(k).full_batch
        other = side[f"other_batch_mode_{k + 1}"]
        first = {kept_full: run.histories[k], not kept_full: other}
        modes = []
        for full in (True, False):
            seeds, j = [first[full]], 1
            while batch_mode_name(k, full, j) in side:
                seeds.append(side[batch_mode_name(k, full, j)])
                j += 1
            modes.append(seeds)
        pairs[key] = (modes[0], modes[1])
    return pairs


def _bests(fits: list[FitHistory]) -> np.ndarray:
    return np.array([h.best_validation_loss for h in fits], dtype=float)


def batch_mode_verdict(fulls: list[FitHistory], minis: list[FitHistory]) -> tuple[str, bool]:
    """The thesis's ordering (mini batch lower) against the seeds' spread: it holds only when
    every mini-batch seed's best validation loss is below every full-batch seed's."""
    full, mini = _bests(fulls), _bests(minis)
    holds = bool(mini.max() < full.min())
    if len(full) == 1 and len(mini) == 1:
        return (
            f"{'mini' if holds else 'full'} batch reached the lower validation loss (one seed)",
            holds,
        )
    spread = (
        f"best validation loss over {len(full)} and {len(mini)} fit seeds: full "
        f"{full.mean():.3f} ({full.min():.3f}-{full.max():.3f}), mini {mini.mean():.3f} "
        f"({mini.min():.3f}-{mini.max():.3f})"
    )
    if holds:
        return f"every mini-batch seed beat every full-batch seed, {spread}", True
    if mini.mean() < full.mean():
        return f"mini batch lower on average but within the seeds' spread, {spread}", False
    return f"full batch lower on average, {spread}", False


def save_batch_modes(
    pairs: dict[str, tuple[FitHistory | list[FitHistory], FitHistory | list[FitHistory]]],
    results: Path,
    scaled_down: str | None,
    wiring: str = "thesis",
) -> tuple[pd.DataFrame, list[Any]]:
    """Figures 8.3 and 8.4: ``pairs[key] = (full-batch, mini-batch)`` fits on one batch, each
    one fit or a list over fit seeds, seed 0 first (:func:`batch_mode_histories`; ``key``
    is the thesis number; the item is saved under ``wiring``'s key).

    Reproduced when, at the thesis's scale, mini batch reaches the lower best validation
    loss, as in both of the thesis's figures, for every seed against every seed
    (:func:`batch_mode_verdict`). The figure draws seed 0's curves and the other seeds'
    validation curves beside them.
    """
    makers = {"Figure 8.3": plots.figure_8_3, "Figure 8.4": plots.figure_8_4}
    rows, figures = [], []
    for base, (fulls, minis) in pairs.items():
        fulls = [fulls] if isinstance(fulls, FitHistory) else list(fulls)
        minis = [minis] if isinstance(minis, FitHistory) else list(minis)
        full, mini = fulls[0], minis[0]
        key = wiring_key(base, wiring)
        thesis = item(key).thesis_values
        rows.append(
            {
                "figure": key,
                "kit full best (loss, iteration)": (
                    round(full.best_validation_loss, 3),
                    full.best_iteration,
                ),
                "thesis full best": thesis["full_batch_best"],
                "kit mini best": (round(mini.best_validation_loss, 3), mini.best_iteration),
                "thesis mini best": thesis["mini_batch_best"],
                "kit full, mini best over seeds (mean)": (
                    round(float(_bests(fulls).mean()), 3),
                    round(float(_bests(minis).mean()), 3),
                ),
            }
        )
        ordering, holds = batch_mode_verdict(fulls, minis)
        numbers = (
            f"seed 0: full {full.best_validation_loss:.3f} at iteration {full.best_iteration}, "
            f"mini {mini.best_validation_loss:.3f} at {mini.best_iteration} (thesis full "
            f"{thesis['full_batch_best'][0]} at {thesis['full_batch_best'][1]}, mini "
            f"{thesis['mini_batch_best'][0]} at {thesis['mini_batch_best'][1]})"
        )
        if scaled_down is not None:
            verdict = (
                f"{_prefix(scaled_down, f'{full.iterations_done} iterations')}{ordering}; "
                f"{numbers}; the thesis's comparison needs budget='thesis'."
            )
        else:
            verdict = (
                f"{ordering} ({'as' if holds else 'unlike'} the thesis: mini lower); {numbers}."
            )
        fig = _mark_wiring(makers[base](full, mini, fulls[1:], minis[1:]), wiring)
        status = "reproduced" if scaled_down is None and holds else "differs"
        values = {
            "full_best": [full.best_validation_loss, full.best_iteration],
            "mini_best": [mini.best_validation_loss, mini.best_iteration],
            "full_best_per_seed": _bests(fulls).tolist(),
            "mini_best_per_seed": _bests(minis).tolist(),
            "claim mini_lower_beyond_spread": "holds" if holds else "does not hold",
        }
        artefacts.save_figure(key, fig, results, status=status, verdict=verdict, values=values)
        figures.append(fig)
    return pd.DataFrame(rows), figures


def save_rewards(
    rewards: list[np.ndarray],
    random_averages: list[float] | None,
    results: Path,
    scaled_down: str | None,
    wiring: str = "thesis",
) -> tuple[pd.DataFrame, Any]:
    """Table 8.4 and Figure 8.5: reward per episode.

    Reproduced only at the thesis's scale and only if the last episode's average
    reward beats every random-policy (ε = 1) episode measured on the same world
    (:func:`~thesis_lib.experiments.chapter8.beats_random`). ``random_averages`` None means the
    data came from a robot the kit cannot run (a replay), so no baseline exists and
    the items are "regenerated".
    """
    key84, key85 = wiring_key("Table 8.4", wiring), wiring_key("Figure 8.5", wiring)
    table = table_8_4(rewards)
    kit = table["kit average reward"].to_numpy()[: len(rewards)]
    thesis = ", ".join(f"{a:+.3f}" for a in item(key84).thesis_values["average_reward"])
    shown = ", ".join(f"{a:+.3f}" for a in kit)
    if random_averages is None:
        better, baseline, status = (
            None,
            "no random policy can be measured on the robot that made this data",
            "regenerated",
        )
    else:
        better = beats_random(float(kit[-1]), random_averages)
        baseline = (
            f"the random policy earned {', '.join(f'{r:+.3f}' for r in random_averages)} in "
            f"{len(random_averages)} fresh episodes of {len(rewards[-1])} steps"
        )
        status = "reproduced" if scaled_down is None and better else "differs"
    ending = {None: "is not compared.", True: "beat them.", False: "did not beat them."}[better]
    verdict = (
        f"{_prefix(scaled_down, 'scaled fits')}average reward per step {shown} against the "
        f"thesis's {thesis}; {baseline}; the last episode {ending}"
    )
    values = {"average_reward": [float(a) for a in kit]}
    if random_averages is not None:
        values["random_policy_average_reward"] = [float(r) for r in random_averages]
    artefacts.save_table(key84, table, results, status=status, verdict=verdict, values=values)
    fig = _mark_wiring(plots.figure_8_5(kit), wiring)
    artefacts.save_figure(key85, fig, results, status=status, verdict=verdict, values=values)
    return table, fig


def save_q_predictions(
    summary: pd.DataFrame, results: Path, scaled_down: str | None, wiring: str = "thesis"
) -> tuple[pd.DataFrame, Any]:
    """Table 8.5 and Figure 8.6 from :func:`thesis_lib.rcnfq.summaries.q_prediction_summary`:
    the thesis's statistic (every step, Q of the action taken) and the greedy-only view.

    Each verdict tests Section 8.3.3's claims on the kit's run and, by the same rule, on
    the thesis's own numbers: Table 8.5 a single favourite greedy action and forward's
    higher mean and maximum Q (:func:`~thesis_lib.experiments.chapter8.table_8_5_claims`),
    Figure 8.6 the mean Q falling from episode to episode and a range that stays wide
    (:func:`~thesis_lib.experiments.chapter8.figure_8_6_claims`). An item is
    reproduced when, at the thesis's scale, each of its claims holds on the kit's run.
    The Q values themselves live on the simulated robot's reward scale and are not
    compared.
    """
    key85, key86 = wiring_key("Table 8.5", wiring), wiring_key("Figure 8.6", wiring)
    thesis = thesis_q_frame()
    last = summary[summary["episode"] == summary["episode"].max()].set_index("action")
    shares = last["greedy_share"].astype(float)
    ending = " The predicted Q values live on the simulated robot's reward scale."
    inferred = (
        " The thesis's greedy shares are inferred from its counts and ε, as if the random"
        " steps split evenly over the actions, so one can fall a little below 0."
    )
    claims85 = table_8_5_claims(summary)
    table = table_8_5(summary)
    artefacts.save_table(
        key85,
        table,
        results,
        status=_claims_status(claims85, scaled_down),
        verdict=_prefix(scaled_down)
        + describe_beside(claims85, table_8_5_claims(thesis))
        + ending
        + inferred,
        values={
            **claim_values(claims85),
            "last_episode_greedy_favourite": str(shares.idxmax()) if shares.notna().any() else "",
            "last_episode_greedy_share": float(shares.max()),
            "last_episode_action_count": [int(c) for c in last["action_count"]],
        },
    )
    claims86 = figure_8_6_claims(summary)
    fig = _mark_wiring(plots.figure_8_6(summary), wiring)
    artefacts.save_figure(
        key86,
        fig,
        results,
        status=_claims_status(claims86, scaled_down),
        verdict=_prefix(scaled_down)
        + describe_beside(claims86, figure_8_6_claims(thesis))
        + ending,
        values={
            **claim_values(claims86),
            "episode_mean_q": [float(m) for m in episode_mean_q(summary)],
            "greedy_episode_mean_q": [float(m) for m in episode_mean_q(summary, "greedy_")],
            "q_range": [float(summary["min"].min()), float(summary["max"].max())],
        },
    )
    return table, fig


def _claims_status(claims: list[Any], scaled_down: str | None) -> str:
    return "reproduced" if scaled_down is None and all_hold(claims) else "differs"


def save_figure_8_7(
    no_dropout: FitHistory,
    with_dropout: FitHistory,
    results: Path,
    scaled_down: str | None,
    wiring: str = "thesis",
) -> Any:
    """Figure 8.7: reproduced when, at the thesis's scale, the fit without dropout shows
    the thesis's overfitting pattern (:func:`~thesis_lib.experiments.chapter8.overfitting_pattern`)
    and its dropout-on twin on the same data and budget does not."""
    overfits, numbers = overfitting_pattern(no_dropout)
    twin_overfits, twin_numbers = overfitting_pattern(with_dropout)
    detail = f"{no_dropout.iterations_done} iterations on {no_dropout.n_train} tuples"
    verdict = (
        f"{_prefix(scaled_down, detail)}without dropout, {numbers}: "
        + (
            "the thesis's overfitting pattern"
            if overfits
            else "not the thesis's overfitting pattern"
        )
        + f"; with dropout, {twin_numbers}"
        + (" (the same pattern)." if twin_overfits else " (no such pattern).")
    )
    status = "reproduced" if scaled_down is None and overfits and not twin_overfits else "differs"
    fig = _mark_wiring(plots.figure_8_7(no_dropout, with_dropout), wiring)
    values = {**_fit_values(no_dropout, "no_dropout_"), **_fit_values(with_dropout, "dropout_")}
    key = wiring_key("Figure 8.7", wiring)
    artefacts.save_figure(key, fig, results, status=status, verdict=verdict, values=values)
    return fig


def save_run_items(
    run: OnlineRun,
    fits: dict[str, SideFit],
    random_averages: list[float] | None,
    results: Path,
    scaled_down: str | None,
    wiring: str = "thesis",
) -> dict[str, Any]:
    """Every item one run of the loop makes (Figures 8.1-8.7, Tables 8.3-8.5), saved
    under ``wiring``'s keys: what notebook 03 does section by section, in one call (it
    makes the 2016 wiring's items this way). ``fits`` are the run's side fits
    (:func:`thesis_lib.experiments.chapter8.side_fits`); ``random_averages`` the
    random-policy baseline of Table 8.4 (None for a replay). Returns the tables and
    figures by item key."""
    made: dict[str, Any] = {}
    made[wiring_key("Figure 8.1", wiring)] = save_figure_8_1(
        run.histories[0], results, scaled_down, wiring
    )
    sweep = sweep_histories(run.side_histories)
    made[wiring_key("Table 8.3", wiring)], made[wiring_key("Figure 8.2", wiring)] = save_sweep(
        sweep, results, scaled_down, wiring
    )
    pairs = batch_mode_histories(run)
    _, figures = save_batch_modes(pairs, results, scaled_down, wiring)
    made.update({wiring_key(k, wiring): f for k, f in zip(pairs, figures)})
    made[wiring_key("Table 8.4", wiring)], made[wiring_key("Figure 8.5", wiring)] = save_rewards(
        run.rewards_per_episode(), random_averages, results, scaled_down, wiring
    )
    summary = experience_q_summary(run.experience)
    made[wiring_key("Table 8.5", wiring)], made[wiring_key("Figure 8.6", wiring)] = (
        save_q_predictions(summary, results, scaled_down, wiring)
    )
    made[wiring_key("Figure 8.7", wiring)] = save_figure_8_7(
        run.side_histories["no_dropout"],
        run.side_histories[with_dropout_name(fits)],
        results,
        scaled_down,
        wiring,
    )
    return made
