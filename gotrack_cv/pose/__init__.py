"""Pose pipelines on one image: the refiner, onboarding (templates over SO(3)) and the pose
estimator from a 2D box."""
