"""The task: what a scenario asks of its robots and when it is done (goals, arrival).

The thresholds here are the one copy the engine and the analysis share: the engine ends a run
when every robot has arrived by them, and the outcome rules (rain_twin.analysis) judge a log
by the same numbers.
"""

from __future__ import annotations

GOAL_THRESHOLD_M = 0.10          # pisa.c: CAC_setGoalInt(..., 10, ...) cm; the runner logs it as ``goal_threshold_m``
# "Stopped": over the last STOPPED_WINDOW_S of the poses, no pose-to-pose speed of the
# centre above STOPPED_SPEED_M_S and no turn rate above STOPPED_YAW_RATE_RAD_S. 1 cm/s is
# 3 % of cruise (0.3 m/s, §6.1); a robot coasting to rest or pivoting in HOLD (its centre
# on a 5.9 cm circle at ~1 rad/s) is well above either.
STOPPED_WINDOW_S = 1.0
STOPPED_SPEED_M_S = 0.01
STOPPED_YAW_RATE_RAD_S = 0.1
