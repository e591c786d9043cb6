"""ROS 2 (Jazzy) on the wire, without a ROS install: base, camera and graph publishing.

``ros2://`` specs name a base (:mod:`.base`) or a camera (:mod:`.camera`); both talk
through a :class:`~.transport.Transport`: zenoh as rmw_zenoh does (:mod:`.zenoh_transport`)
or DDS with Cyclone (:mod:`.dds_transport`). Messages are CDR from rosbags
(:mod:`.messages`); names, QoS and liveliness tokens are in :mod:`.names`.
Needs the ``ros2`` extra (``pip install 'escort-robot[ros2]'``); importing this package
imports none of it.
"""
