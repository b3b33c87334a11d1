"""Harnesses that run the whole stack on the simulated robot (rmpc_demo, rmpc_faults, tests).

- :mod:`.plan`: :class:`~.plan.RunPlan`, what one run is (scenario, robot, frames, parameters);
- :mod:`.interface`: :class:`~.interface.Stack`, what both stacks offer a run;
- :mod:`.threads`: :class:`~.threads.ThreadStack`, every node in one process, a thread each;
- :mod:`.processes`: :class:`~.processes.ProcStack`, every node a process of its own, read
  back from its topics;
- :mod:`.launch`: one node process, the CAN bus server, parameter files and DDS environment;
- :mod:`.probes`: the CAN sniffer, the machine-stall monitor and the e-stop box of the
  fault matrix.
"""
