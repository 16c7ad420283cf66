"""The simulation layer: scenarios, the in-process closed loop and its metrics, the fmpy
co-simulation master over the FMUs, the SSP package of the loop, and the batch simulator."""
