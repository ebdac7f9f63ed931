"""The nodes, their shared glue (executors, inputs, diagnostics) and the vehicle process."""
