<?xml version="1.0"?>
<!-- Only the name and version are read (by roslibrust_codegen, at build time). -->
<package format="2">
  <name>geometry_msgs</name>
  <version>1.0.0</version>
  <description>geometry_msgs message definitions used by tactus (see ../README.md)</description>
  <maintainer email="none@example.invalid">tactus</maintainer>
  <license>BSD</license>
</package>
