"""Planner evaluation: the metrics of Sec. VII-C, the paper's score and the harness that runs
planners side by side on shared goals and seeds."""
