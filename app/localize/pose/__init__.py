"""The metric 6-DoF pose of a query photo: its camera (``camera``), 2D-3D matching and PnP
(``pnp``), the verified pose with its refusals (``estimate``) and the step of ``localize``
that runs it (``step``).
"""
