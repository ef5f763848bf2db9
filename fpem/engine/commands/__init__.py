"""What drives the engine: throttle, load and misfire inputs, spark advance, the engine
controller's deceleration fuel cut-off."""
