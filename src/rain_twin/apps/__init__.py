"""The applications on top of the twin: the CLI (cli, cliargs, vision_cli), the scenario runner
(run), sweeps (sweep), the Gymnasium and PettingZoo environments (envs) and the reference GRP (policy)."""
