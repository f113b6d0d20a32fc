<?xml version="1.0" encoding="UTF-8"?>
<!-- Lane-to-lane movements. Per approach: lane 0 right turn, lanes 1-3 through, lane 4 left turn. -->
<connections>
    <!-- SB -->
    <connection from="N2C" to="C2W" fromLane="0" toLane="0"/>
    <connection from="N2C" to="C2S" fromLane="1" toLane="0"/>
    <connection from="N2C" to="C2S" fromLane="2" toLane="1"/>
    <connection from="N2C" to="C2S" fromLane="3" toLane="2"/>
    <connection from="N2C" to="C2E" fromLane="4" toLane="2"/>
    <!-- WB -->
    <connection from="E2C" to="C2N" fromLane="0" toLane="0"/>
    <connection from="E2C" to="C2W" fromLane="1" toLane="0"/>
    <connection from="E2C" to="C2W" fromLane="2" toLane="1"/>
    <connection from="E2C" to="C2W" fromLane="3" toLane="2"/>
    <connection from="E2C" to="C2S" fromLane="4" toLane="2"/>
    <!-- NB -->
    <connection from="S2C" to="C2E" fromLane="0" toLane="0"/>
    <connection from="S2C" to="C2N" fromLane="1" toLane="0"/>
    <connection from="S2C" to="C2N" fromLane="2" toLane="1"/>
    <connection from="S2C" to="C2N" fromLane="3" toLane="2"/>
    <connection from="S2C" to="C2W" fromLane="4" toLane="2"/>
    <!-- EB -->
    <connection from="W2C" to="C2S" fromLane="0" toLane="0"/>
    <connection from="W2C" to="C2E" fromLane="1" toLane="0"/>
    <connection from="W2C" to="C2E" fromLane="2" toLane="1"/>
    <connection from="W2C" to="C2E" fromLane="3" toLane="2"/>
    <connection from="W2C" to="C2N" fromLane="4" toLane="2"/>
</connections>
