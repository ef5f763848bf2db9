"""The mean-value air path (throttle, intake manifold), fuel film, friction and load, the
throttle positioner of the controller, and the air balance between air path and cylinders."""
