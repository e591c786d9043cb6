"""The synthetic escort world: venues, routes, people and the crowd, rendering, labels,
identities, sequences and the dataset format (what training draws its data from).

It sits below the runtime and training and imports none of them, nor the experiments on
it (``escort_robot.sim``: the closed loop, sweeps, fuzzing, comparison); docs/architecture.md.
"""
