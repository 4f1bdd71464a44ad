"""Raw-log formats shared by both domains: ROS 2 message schemas, CDR encoding, MCAP I/O."""
