"""The ground floor of every flexarm node: rclpy and message types only, no core, no hardware."""
