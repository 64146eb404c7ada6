"""Controllers shipped as plug-ins (:mod:`pvq_nodes.core.controller`), each named in a scenario as
``pvq_nodes.core.controllers.<module>:<Class>``: :mod:`.opf` (the thesis' exact OPF, as the built-in dispatcher
solves it), :mod:`.lindistflow` (the linearised OPF as a convex QP) and :mod:`.unity` (unity power factor: every
Q 0). Guide: docs/controllers.md. No ROS.
"""
