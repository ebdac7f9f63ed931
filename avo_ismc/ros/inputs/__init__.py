"""What the nodes make of their inputs, without rclpy: joins, snapshots, peers, deadlines."""
