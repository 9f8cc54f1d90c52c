"""The tracking task: the reference command, the MDP terms (rewards, observations,
terminations, the hoist and balance layers, feedforward) and the batched environment."""
