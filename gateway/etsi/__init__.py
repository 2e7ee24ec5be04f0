"""ETSI ITS messages (CPM, CAM) on UDP, bridged to the testbed's zenoh messages."""
