<launch>
  <!-- skelgrasp vision node. mode: service, topic or both. -->
  <arg name="mode" default="service"/>
  <arg name="depth" default="/camera/depth/image_rect_raw"/>
  <arg name="info" default="/camera/depth/camera_info"/>
  <arg name="strategy" default="skeleton"/>
  <!-- stream: topic frames keep the support of the frame before while they agree with it -->
  <arg name="stream" default="true"/>
  <node pkg="skelgrasp_ros" type="skelgrasp_node" name="skelgrasp" output="screen">
    <param name="mode" value="$(arg mode)"/>
    <param name="strategy" value="$(arg strategy)"/>
    <param name="stream" value="$(arg stream)"/>
    <remap from="depth" to="$(arg depth)"/>
    <remap from="camera_info" to="$(arg info)"/>
  </node>
</launch>
