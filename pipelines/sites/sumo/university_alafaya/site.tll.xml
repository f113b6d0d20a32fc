<?xml version="1.0" encoding="UTF-8"?>
<!-- Fixed-time program, 90 s cycle. Southbound through (SBT): 31 s green, 4 s yellow, 55 s red.
     Link index order: SB links 0-4, WB 5-9, NB 10-14, EB 15-19; within an approach right, through x3, left.
     Lefts are protected only; right turns follow their through movement. -->
<tlLogics>
    <tlLogic id="C" type="static" programID="fixed90" offset="0">
        <phase duration="31" state="GGGGrrrrrrGGGGrrrrrr" name="NS through green"/>
        <phase duration="4" state="yyyyrrrrrryyyyrrrrrr" name="NS through yellow"/>
        <phase duration="2" state="rrrrrrrrrrrrrrrrrrrr" name="all red"/>
        <phase duration="10" state="rrrrrrrrrGrrrrrrrrrG" name="EW left green"/>
        <phase duration="3" state="rrrrrrrrryrrrrrrrrry" name="EW left yellow"/>
        <phase duration="1" state="rrrrrrrrrrrrrrrrrrrr" name="all red"/>
        <phase duration="22" state="rrrrrGGGGrrrrrrGGGGr" name="EW through green"/>
        <phase duration="4" state="rrrrryyyyrrrrrryyyyr" name="EW through yellow"/>
        <phase duration="1" state="rrrrrrrrrrrrrrrrrrrr" name="all red"/>
        <phase duration="8" state="rrrrGrrrrrrrrrGrrrrr" name="NS left green"/>
        <phase duration="3" state="rrrryrrrrrrrrryrrrrr" name="NS left yellow"/>
        <phase duration="1" state="rrrrrrrrrrrrrrrrrrrr" name="all red"/>
    </tlLogic>
    <connection from="N2C" to="C2W" fromLane="0" toLane="0" tl="C" linkIndex="0"/> <!-- SB right -->
    <connection from="N2C" to="C2S" fromLane="1" toLane="0" tl="C" linkIndex="1"/> <!-- SB through -->
    <connection from="N2C" to="C2S" fromLane="2" toLane="1" tl="C" linkIndex="2"/> <!-- SB through -->
    <connection from="N2C" to="C2S" fromLane="3" toLane="2" tl="C" linkIndex="3"/> <!-- SB through -->
    <connection from="N2C" to="C2E" fromLane="4" toLane="2" tl="C" linkIndex="4"/> <!-- SB left -->
    <connection from="E2C" to="C2N" fromLane="0" toLane="0" tl="C" linkIndex="5"/> <!-- WB right -->
    <connection from="E2C" to="C2W" fromLane="1" toLane="0" tl="C" linkIndex="6"/> <!-- WB through -->
    <connection from="E2C" to="C2W" fromLane="2" toLane="1" tl="C" linkIndex="7"/> <!-- WB through -->
    <connection from="E2C" to="C2W" fromLane="3" toLane="2" tl="C" linkIndex="8"/> <!-- WB through -->
    <connection from="E2C" to="C2S" fromLane="4" toLane="2" tl="C" linkIndex="9"/> <!-- WB left -->
    <connection from="S2C" to="C2E" fromLane="0" toLane="0" tl="C" linkIndex="10"/> <!-- NB right -->
    <connection from="S2C" to="C2N" fromLane="1" toLane="0" tl="C" linkIndex="11"/> <!-- NB through -->
    <connection from="S2C" to="C2N" fromLane="2" toLane="1" tl="C" linkIndex="12"/> <!-- NB through -->
    <connection from="S2C" to="C2N" fromLane="3" toLane="2" tl="C" linkIndex="13"/> <!-- NB through -->
    <connection from="S2C" to="C2W" fromLane="4" toLane="2" tl="C" linkIndex="14"/> <!-- NB left -->
    <connection from="W2C" to="C2S" fromLane="0" toLane="0" tl="C" linkIndex="15"/> <!-- EB right -->
    <connection from="W2C" to="C2E" fromLane="1" toLane="0" tl="C" linkIndex="16"/> <!-- EB through -->
    <connection from="W2C" to="C2E" fromLane="2" toLane="1" tl="C" linkIndex="17"/> <!-- EB through -->
    <connection from="W2C" to="C2E" fromLane="3" toLane="2" tl="C" linkIndex="18"/> <!-- EB through -->
    <connection from="W2C" to="C2N" fromLane="4" toLane="2" tl="C" linkIndex="19"/> <!-- EB left -->
</tlLogics>
