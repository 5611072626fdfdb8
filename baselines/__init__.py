"""Baseline policies: the paper's UAV MPC, random, and trained SB3 models."""
