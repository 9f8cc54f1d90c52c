"""roofopt_rl: simulation, learning and deployment (:mod:`roofopt_rl.deploy`) of G1 tracking policies.

Imports nothing itself, so that ``import roofopt_rl.deploy.runner`` stays free of the
learning stack (torch, Stable-Baselines3, Gymnasium).
"""
