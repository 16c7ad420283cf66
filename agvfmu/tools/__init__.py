"""Tools over the layers below: figures, benchmarks and gain tuning."""
