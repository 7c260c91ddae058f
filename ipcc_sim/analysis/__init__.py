"""Interaction analysis: IPCC sign patterns vs follow/yield labels, Monte Carlo truth, yaw approximation."""
