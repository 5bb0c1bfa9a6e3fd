"""Seeing what the vehicle did.

Rerun recordings of episodes (:mod:`plume_rl.viz.rerun_log`) and the paper's figures (:mod:`plume_rl.viz.figures`).
"""
