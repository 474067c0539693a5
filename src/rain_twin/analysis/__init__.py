"""Read a run log back, compute the run's metrics, draw its plots.

Four parts: :mod:`.reader` (``read_log`` and the :class:`Log` it gives, even from a
truncated file), :mod:`.metrics` (geometry and the outcome rules over whole arrays),
:mod:`.summary` (summary.json: ``summarize_mcap`` folds a file's records in bounded
memory, ``summarize`` a Log in memory, with the same code) and :mod:`.plots` (the PNGs of
``rain-twin replay``). The names below are re-exported so
``from rain_twin.analysis import read_log, summarize`` keeps working.
"""

from rain_twin.analysis.metrics import (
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
    arena_bounds,
    arena_walls,
    camera_view_bounds,
    chassis_corners,
    chassis_obstacle_distances,
    contact_episodes,
    contact_intervals,
    control_shares,
    convex_quad_distance,
    end_clearance,
    end_of_run,
    localization_errors,
    obstacle_clearance,
    outcome_word,
    path_length,
    policy_summary,
    rect_corners,
    rect_rect_distance,
    reserved_disc_min_distance,
    robot_outcome,
    state_at,
    state_share,
    step_rates,
    stopped_at_end,
    summarize_arrays,
    time_to_goal,
    true_runs,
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
    read_log,
    readable_records,
    scenario_ids,
    scenario_obstacles,
    scenario_starts,
    walk_log,
)
from rain_twin.analysis.summary import PairwiseSum, SummaryFold, mcap_message_counts, summarize, summarize_mcap
from rain_twin.runlog.writer import scenario_goals
