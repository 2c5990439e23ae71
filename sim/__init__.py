"""PyBullet simulation backend for feedd: a Franka Panda with a spoon, a bowl of food, a person.

Implements feedd's driver protocol (``feedd.drivers.protocol``) and is registered under the
entry-point group ``feedd.drivers`` as ``pybullet`` (``sim.driver:create_driver``). Imports feedd only.
"""
