"""The robot side, ROS-free: the safety filter every command to an arm (real or simulated) passes
(``safety``), driver profiles (``profile``), the e-stop latch and go-home (``supervisor``), where success
comes from on hardware (``success``), robot configs (``config``) and ``flora doctor``'s checks (``doctor``)."""
