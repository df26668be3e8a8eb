"""The closed-loop simulator: plant, actuator and sensors around a controller, and the metrics."""
