<?xml version="1.0" encoding="UTF-8"?>
<!-- University Blvd (east-west) @ Alafaya Trail (north-south), Orlando FL.
     SUMO metres, x east, y north, origin at the intersection centre. -->
<nodes>
    <node id="C" x="0.0" y="0.0" type="traffic_light" tl="C"/>
    <node id="N" x="0.0" y="420.0" type="priority"/>
    <node id="S" x="0.0" y="-420.0" type="priority"/>
    <node id="E" x="420.0" y="0.0" type="priority"/>
    <node id="W" x="-420.0" y="0.0" type="priority"/>
</nodes>
