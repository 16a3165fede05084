"""The grasp planner: contact energy, simulated annealing, gradient refinement, native kernels."""
