"""rclpy nodes: thin adapters converting messages to arrays and scheduling the filter's work."""
