"""Tasks built on the simulation layer."""
