"""Thin front ends over the task: gymnasium Env and VectorEnv, SB3 adapters, PettingZoo, rendering."""
