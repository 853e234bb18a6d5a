"""Training runs: Algorithm 2's loop (``trainer``) and the ``urplanner train`` command.

Above ``agents`` (the RL algorithms), ``planning`` and ``evaluation`` (what validation
measures) and ``diffusion`` (expert data): it assembles them, none of them imports it.
"""
