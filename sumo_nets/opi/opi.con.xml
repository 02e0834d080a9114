<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <connection from="W" to="E" fromLane="1" toLane="1"/>
    <connection from="W" to="E" fromLane="2" toLane="2"/>
    <connection from="W" to="E" fromLane="3" toLane="3"/>
    <crossing node="M" edges="W" priority="false" width="3.0"/>
</connections>
