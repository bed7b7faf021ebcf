"""The aided error-state EKF: error state, configuration, model, compiled kernel, runner, smoother, reports."""
