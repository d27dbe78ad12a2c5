"""Scoring, metrics, policies, training, the paper's reproduction and the command line."""
