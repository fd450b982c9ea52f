"""Pieces every Kin package shares: config errors, sample origins, ROS helpers.

`kin_common.errors` and `kin_common.origins` are pure Python; the ROS helpers live in
their own modules (`qos`, `cloud`, `diagnostics`, `runner`) so pure code never imports rclpy.
"""
