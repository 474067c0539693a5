"""The bottom layer: simulated time (the scheduler), Contiki processes, hardware timers.

Nothing here imports the rest of the project or MuJoCo.
"""
