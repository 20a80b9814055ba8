"""barlift: co-simulation and null-space control of cooperative aerial transport.

Subpackages (each a top-level folder of the repository, see DESIGN §1):
``barlift.bus`` (Zenoh bus, messages, timing), ``barlift.sims`` (pure dynamic models and
their nodes), ``barlift.controller`` (formation controller, adaptation stages),
``barlift.bridges`` (MAVLink, MCAP recorder, replay, report) and ``barlift.deploy``
(scenario, launcher, CLI).
"""

__version__ = "0.1.0"
