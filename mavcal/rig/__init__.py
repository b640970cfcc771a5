"""The gimbal rig: Dynamixel driver, 3-2-1 kinematics, motion plans, plan execution and safety.

Public API: :class:`mavcal.rig.runner.Rig` (``open``/``close`` or ``with``, ``run(plan, fc_samples,
on_progress) -> RigLog``, ``move_to``, ``present``), :mod:`mavcal.rig.plans` (``StaticPose``,
``Rotation``, ``Sweep``, ``Plan``, ``resolve``, ``load``/``save``, ``rig_time``), :mod:`mavcal.rig.config`
(``RigConfig``, ``load``/``save``) and :mod:`mavcal.rig.kinematics` (steps, joints, Euler, R_BE,
quaternion, body rates). Never imports mavcal.sim: everything about the rig comes over the bus.
"""
