//! Reading and writing MCAP files: ros2msg schemas, CDR encoding, recovery.
