"""The G1 as the controller sees it: motor constants and the train/deploy contract.

Plain numpy, no simulator or learning library: the training scene, the safety layer and
the hardware runner read the same numbers from here (:mod:`.constants`, :mod:`.contract`).
The robot's description (meshes, named points, kinematics) stays in :mod:`roofopt.g1`.
"""
