"""Simulated grasp trials: a pybullet UR5 cell that sees with an RGB-D camera and grasps what it detects.

Modules, in the order a trial uses them: :mod:`grasp.ur5` (the arm from its DH parameters),
:mod:`grasp.gripper`, :mod:`grasp.cell` (the pybullet world), :mod:`grasp.scenery` (table tops and
distractors), :mod:`grasp.clutter` (dense piles), :mod:`grasp.camera` (the RGB-D sensor),
:mod:`grasp.perception` (oracle or detector), :mod:`grasp.grasp_pose`, :mod:`grasp.ik`,
:mod:`grasp.trials` (the paper's protocol), :mod:`grasp.feed` (the handover loop), :mod:`grasp.tuning`
(detector thresholds on tuning seeds) and :mod:`grasp.report`.
"""
