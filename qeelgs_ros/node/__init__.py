"""The rclpy node: everything in the package that imports rclpy."""
