"""Closing, scoring and testing grasps: autograsp, epsilon quality, the hold test, one evaluation."""
