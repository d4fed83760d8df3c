"""Per-sensor publishers of the simulator: each turns the true world into the messages its driver records."""
