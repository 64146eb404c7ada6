"""Independent reference solvers (pandapower, PYPOWER) used as test oracles. Test code only."""
