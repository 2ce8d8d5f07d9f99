"""Whether a config can ever select a CBV: :func:`cbv_selection_problems` (its episode, traffic and CBV
settings together)."""

from __future__ import annotations

from rift_env.config.env import EnvConfig


def first_selection_step(cfg: EnvConfig) -> int | None:
    """The first step at which the world runs CBV selection (a multiple of ``cbv_selection_interval``
    at or after ``cbv_warmup_s``, before the step that ends a full-length scenario), or None."""
    interval, dt, warmup = cfg.cbv.cbv_selection_interval, cfg.episode.dt, cfg.cbv.cbv_warmup_s
    start = interval * max(1, int(warmup / dt / interval) - 1)  # at or before the first candidate step
    for step in range(start, cfg.episode_steps, interval):
        if step * dt >= warmup - 1e-9:  # the world's test (sim/world.py)
            return step
    return None


def cbv_selection_problems(cfg: EnvConfig, road_diameter: float | None = None) -> tuple[str, ...]:
    """Why a populated episode under ``cfg`` could never select a CBV; empty when it can.

    These settings are valid for rule-based traffic and hand-built scenes (``World``,
    ``RiftSimulation.reset_traffic``), where no CBV is wanted, so :class:`EnvConfig` accepts them;
    the environments, whose agents are the CBVs, refuse them when they are built. The conditions
    follow ``World.cbv_candidates`` / ``World.select_new_cbvs`` and ``cbv.selection``:

    * background vehicles exist (``num_vehicles >= 1``) and a selection step comes before the end of
      a full-length scenario (``cbv_warmup_s``, ``cbv_selection_interval``, ``episode_duration_s``);
    * the AV's route holds at least one interaction point (``interaction_horizon >=
      interaction_spacing``), points can lie in a candidate's cone (``interaction_cone_deg > 0``);
    * ``delta >= interaction_spacing``: points are ``interaction_spacing`` apart along the AV's route,
      so ``|D_bv - D_av|`` is resolved no finer than that and a smaller ``delta`` is met only by the
      luck of the sampling grid;
    * the candidate band ``cbv_distance_range`` has a width (``low < high``) and its near edge can
      reach an interaction point: every point lies within ``interaction_horizon`` of the AV, so a
      candidate ``low`` metres away is at least ``low - interaction_horizon`` from every point, which
      must be within ``interaction_max_distance`` and (being a lower bound of ``D_bv``) below
      ``interaction_horizon + delta``; with ``road_diameter`` (the largest distance between two points
      of the road [m]), ``low`` must not exceed it.

    Args:
        cfg: the configuration.
        road_diameter: the scenario road's diameter [m], or None to skip that test.

    Returns:
        One sentence per problem, naming the fields.
    """
    cbv = cfg.cbv
    problems = []
    low, high = cbv.cbv_distance_range
    horizon, spacing = cbv.interaction_horizon, cbv.interaction_spacing
    if cfg.traffic.num_vehicles < 1:
        problems.append("num_vehicles is 0: there is no background vehicle to select")
    if first_selection_step(cfg) is None:
        problems.append(f"no selection step before the end of the episode: selection runs every "
                        f"cbv_selection_interval={cbv.cbv_selection_interval} steps from cbv_warmup_s="
                        f"{cbv.cbv_warmup_s} s, and the episode ends at episode_duration_s={cfg.episode_duration_s} s")
    if horizon < spacing:
        problems.append(f"interaction_horizon ({horizon} m) < interaction_spacing ({spacing} m): the AV's route "
                        "holds no interaction point")
    if cbv.interaction_cone_deg <= 0.0:
        problems.append("interaction_cone_deg is 0: no interaction point lies inside a candidate's cone; use > 0")
    if cbv.delta < spacing:
        problems.append(f"delta ({cbv.delta} m) < interaction_spacing ({spacing} m): interaction points are "
                        "interaction_spacing apart, so |D_bv - D_av| is resolved no finer than that; use "
                        "delta >= interaction_spacing")
    if not low < high:
        problems.append(f"cbv_distance_range {cbv.cbv_distance_range} is empty: use low < high")
    if low > horizon + cbv.interaction_max_distance:
        problems.append(f"cbv_distance_range[0] ({low} m) > interaction_horizon + interaction_max_distance "
                        f"({horizon + cbv.interaction_max_distance} m): every candidate is farther than "
                        "interaction_max_distance from every interaction point")
    elif low >= 2.0 * horizon + cbv.delta:
        problems.append(f"cbv_distance_range[0] ({low} m) >= 2 * interaction_horizon + delta "
                        f"({2.0 * horizon + cbv.delta} m): every candidate's D_bv exceeds D_av + delta")
    if road_diameter is not None and low > road_diameter:
        problems.append(f"cbv_distance_range[0] ({low} m) exceeds the road's diameter ({road_diameter:.1f} m): "
                        "no vehicle is that far from the AV")
    return tuple(problems)


def check_cbv_selection(cfg: EnvConfig, road_diameter: float | None = None) -> None:
    """Raise :class:`ValueError` listing :func:`cbv_selection_problems`, if any."""
    problems = cbv_selection_problems(cfg, road_diameter)
    if problems:
        raise ValueError("this configuration can never select a CBV (an environment needs CBVs as its agents): "
                         + "; ".join(problems))
