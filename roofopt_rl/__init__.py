"""roofopt_rl: simulation, learning and deployment of G1 tracking policies."""
