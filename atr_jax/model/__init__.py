"""The hand, the objects and the scene they make: geometry, kinematics, distance fields."""
