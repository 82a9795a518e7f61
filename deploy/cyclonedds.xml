<?xml version="1.0" encoding="UTF-8"?>
<!-- The DDS bridge's Cyclone DDS configuration (services/bridge; CYCLONEDDS_URI points here unless the user's
     own is set). Interface: Cyclone picks one; inside deploy/isolated-bus.sh that is the namespace's lo.
     IgnoreTypeInformation: rmw_fastrtps (a real rclpy node on the ROS wheels) sends type information that
     Cyclone would otherwise match on for larger types such as sensor_msgs/Image; ignoring it matches by the
     type name as ROS 2 does (measured: Image 0/20 without it, 20/20 with it; issue 42). -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <Compatibility>
      <IgnoreTypeInformation>1.15</IgnoreTypeInformation>
    </Compatibility>
  </Domain>
</CycloneDDS>
