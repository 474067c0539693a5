"""Read a run log back, compute the run's metrics, draw its plots.

Five parts: :mod:`.reader` (``read_log`` and the :class:`Log` it gives, even from a
truncated file), :mod:`.metrics` (the geometry and per-sample series: clearances, goal
entries, localisation errors), :mod:`.rules` (the outcome rules and the per-record counts,
each written once), :mod:`.summary` (summary.json, its one implementation: a fold over the
log's records that ``summarize_mcap`` runs on a file in bounded memory and ``summarize`` on a
Log in memory) and :mod:`.plots` (the PNGs of ``rain-twin replay``). The names below are
re-exported so ``from rain_twin.analysis import read_log, summarize`` keeps working.
"""

from rain_twin.analysis.intervals import contact_intervals, state_at, true_runs
from rain_twin.analysis.metrics import (
    camera_view_bounds,
    arena_bounds,
    chassis_corners,
    chassis_obstacle_distances,
    convex_quad_distance,
    localization_errors,
    obstacle_clearance,
    path_length,
    policy_summary,
    rect_corners,
    rect_rect_distance,
    time_to_goal,
)
from rain_twin.analysis.rules import (
    APF_SHARE_MIN,
    CONTACT_EPISODE_GAP_S,
    GRIND_MIN_CONTACT_S,
    GRIND_MIN_EPISODES,
    GRP_SHARE_MIN,
    GRP_STATES,
    MOVING_MIN_M,
    OUTCOMES,
    PINNED_MAX_PATH_M,
    PINNED_MIN_S,
    PINNED_WINDOW_S,
    PROGRESS_MIN_M,
    PROGRESS_WINDOW_S,
    STOPPED_SPEED_M_S,
    STOPPED_WINDOW_S,
    STOPPED_YAW_RATE_RAD_S,
    TOUCH_CLEARANCE_M,
    EndOfRun,
    contact_episodes,
    end_clearance,
    end_of_run,
    outcome_word,
    state_share,
    step_rates,
    stopped_at_end,
)
from rain_twin.analysis.plots import plots
from rain_twin.analysis.reader import (
    CONTACT_PERIOD_S,
    CONTACT_REPEAT_S,
    GOAL_THRESHOLD_M,
    NS,
    Log,
    LogSink,
    PoseTrack,
    Series,
    Walk,
    arena_walls,
    read_log,
    readable_records,
    scenario_ids,
    scenario_obstacles,
    scenario_starts,
    walk_log,
)
from rain_twin.analysis.summary import (
    SummaryFold,
    control_shares,
    mcap_message_counts,
    reserved_disc_min_distance,
    robot_outcome,
    summarize,
    summarize_arrays,
    summarize_mcap,
    visible_pushes,
)
from rain_twin.runlog.writer import scenario_goals
