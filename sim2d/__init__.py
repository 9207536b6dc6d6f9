"""retask 2-D simulation: a pymunk Hello Robot Stretch in the lab, scenarios and the headless runner."""
