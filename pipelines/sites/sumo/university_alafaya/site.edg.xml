<?xml version="1.0" encoding="UTF-8"?>
<!-- Approaches have five lanes: 0 right turn, 1-3 through, 4 left turn; exits have three.
     N2C is the study approach (southbound Alafaya Trail). Speed limit 14 m/s everywhere. -->
<edges>
    <edge id="N2C" from="N" to="C" numLanes="5" speed="14.0" priority="2"/>
    <edge id="S2C" from="S" to="C" numLanes="5" speed="14.0" priority="2"/>
    <edge id="E2C" from="E" to="C" numLanes="5" speed="14.0" priority="1"/>
    <edge id="W2C" from="W" to="C" numLanes="5" speed="14.0" priority="1"/>
    <edge id="C2N" from="C" to="N" numLanes="3" speed="14.0" priority="2"/>
    <edge id="C2S" from="C" to="S" numLanes="3" speed="14.0" priority="2"/>
    <edge id="C2E" from="C" to="E" numLanes="3" speed="14.0" priority="1"/>
    <edge id="C2W" from="C" to="W" numLanes="3" speed="14.0" priority="1"/>
</edges>
