"""Network-degradation experiments: sweeps of link profiles × swarm sizes × seeds.

`spec` reads the experiment TOML and expands it into runs, `exchange` is the in-process
state exchange that goes through the real codec and the netem link emulator, `runner` flies
one run (in process or with the real launcher) and the sweep, `results` writes
`results.csv` and the heat maps.
"""
