"""Evaluation: error metrics, Monte Carlo drivers, result files."""
