"""Studies over many runs: parameter sweeps and gain tuning (sweep), and the timing of an FMU or a
system against a period's budget (timing). Above everything but the command line."""
