<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="W" from="W0" to="M" priority="2" numLanes="4" speed="13.89">
        <lane index="0" allow="pedestrian" width="2.0"/>
        <lane index="1" allow="custom1" width="2.5"/>
        <lane index="2" allow="passenger" width="3.2"/>
        <lane index="3" allow="passenger" width="3.2"/>
    </edge>
    <edge id="E" from="M" to="E0" priority="2" numLanes="4" speed="13.89">
        <lane index="0" allow="pedestrian" width="2.0"/>
        <lane index="1" allow="custom1" width="2.5"/>
        <lane index="2" allow="passenger" width="3.2"/>
        <lane index="3" allow="passenger" width="3.2"/>
    </edge>
    <edge id="SM" from="S" to="M" priority="1" numLanes="1" speed="5.0" width="2.0" allow="pedestrian"/>
    <edge id="MN" from="M" to="N" priority="1" numLanes="1" speed="5.0" width="2.0" allow="pedestrian"/>
</edges>
