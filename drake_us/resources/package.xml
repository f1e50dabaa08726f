<?xml version="1.0"?>
<!-- Makes this folder the `drake_us` package of a Drake PackageMap:
     package://drake_us/urdf/iiwa14.urdf, package://drake_us/urdf/probe_holder.urdf, ... -->
<package format="2">
  <name>drake_us</name>
  <version>0.1.0</version>
  <description>drake_us robot models (iiwa 14, probe holder with F/T sensor and IMU, bed)</description>
  <maintainer email="drake_us@example.org">drake_us</maintainer>
  <license>BSD-3-Clause</license>
</package>
