<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-12T13:14:18.854139+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="/work/main/src/drs_torchrl/sumo_nets/opi/opi.nod.xml"/>
        <edge-files value="/work/main/src/drs_torchrl/sumo_nets/opi/opi.edg.xml"/>
        <connection-files value="/work/main/src/drs_torchrl/sumo_nets/opi/opi.con.xml"/>
    </input>

    <output>
        <output-file value="/work/main/src/drs_torchrl/sumo_nets/opi/opi.net.xml"/>
    </output>

    <processing>
        <offset.disable-normalization value="true"/>
    </processing>

    <junctions>
        <no-internal-links value="false"/>
        <no-turnarounds value="true"/>
    </junctions>

    <pedestrian>
        <walkingareas value="true"/>
    </pedestrian>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" walkingareas="true" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,-30.00,400.00,30.00" origBoundary="0.00,-30.00,400.00,30.00" projParameter="!"/>

    <edge id=":M_0" function="internal">
        <lane id=":M_0_0" index="0" allow="custom1" speed="13.89" length="5.00" width="2.50" shape="198.50,-7.65 203.50,-7.65"/>
        <lane id=":M_0_1" index="1" allow="passenger" speed="13.89" length="5.00" width="3.20" shape="198.50,-4.80 203.50,-4.80"/>
        <lane id=":M_0_2" index="2" allow="passenger" speed="13.89" length="5.00" width="3.20" shape="198.50,-1.60 203.50,-1.60"/>
    </edge>
    <edge id=":M_c0" function="crossing" crossingEdges="W">
        <lane id=":M_c0_0" index="0" allow="pedestrian" speed="2.78" length="8.90" width="3.00" shape="201.00,-0.00 201.00,-8.90" outlineShape="199.50,-0.00 199.50,-8.90 202.50,-8.90 202.50,0.00"/>
    </edge>
    <edge id=":M_w0" function="walkingarea">
        <lane id=":M_w0_0" index="0" allow="pedestrian" speed="2.78" length="1.50" width="3.00" shape="202.50,-0.00 199.50,-0.00 200.00,1.50 202.00,1.50"/>
    </edge>
    <edge id=":M_w1" function="walkingarea">
        <lane id=":M_w1_0" index="0" allow="pedestrian" speed="2.78" length="3.49" width="3.00" shape="203.50,-8.90 203.50,-10.90 202.00,-12.40 200.00,-12.40 198.50,-10.90 198.50,-8.90 199.50,-8.90 202.50,-8.90"/>
    </edge>

    <edge id="E" from="M" to="E0" priority="2">
        <lane id="E_0" index="0" allow="pedestrian" speed="13.89" length="196.50" width="2.00" shape="203.50,-9.90 400.00,-9.90"/>
        <lane id="E_1" index="1" allow="custom1" speed="13.89" length="196.50" width="2.50" shape="203.50,-7.65 400.00,-7.65"/>
        <lane id="E_2" index="2" allow="passenger" speed="13.89" length="196.50" width="3.20" shape="203.50,-4.80 400.00,-4.80"/>
        <lane id="E_3" index="3" allow="passenger" speed="13.89" length="196.50" width="3.20" shape="203.50,-1.60 400.00,-1.60"/>
    </edge>
    <edge id="MN" from="M" to="N" priority="1">
        <lane id="MN_0" index="0" allow="pedestrian" speed="5.00" length="28.50" width="2.00" shape="201.00,1.50 201.00,30.00"/>
    </edge>
    <edge id="SM" from="S" to="M" priority="1">
        <lane id="SM_0" index="0" allow="pedestrian" speed="5.00" length="17.60" width="2.00" shape="201.00,-30.00 201.00,-12.40"/>
    </edge>
    <edge id="W" from="W0" to="M" priority="2">
        <lane id="W_0" index="0" allow="pedestrian" speed="13.89" length="198.50" width="2.00" shape="0.00,-9.90 198.50,-9.90"/>
        <lane id="W_1" index="1" allow="custom1" speed="13.89" length="198.50" width="2.50" shape="0.00,-7.65 198.50,-7.65"/>
        <lane id="W_2" index="2" allow="passenger" speed="13.89" length="198.50" width="3.20" shape="0.00,-4.80 198.50,-4.80"/>
        <lane id="W_3" index="3" allow="passenger" speed="13.89" length="198.50" width="3.20" shape="0.00,-1.60 198.50,-1.60"/>
    </edge>

    <junction id="E0" type="dead_end" x="400.00" y="0.00" incLanes="E_0 E_1 E_2 E_3" intLanes="" shape="400.00,-10.90 400.00,0.00"/>
    <junction id="M" type="priority" x="200.00" y="0.00" incLanes="SM_0 W_0 W_1 W_2 W_3 :M_w0_0" intLanes=":M_0_0 :M_0_1 :M_0_2 :M_c0_0" shape="200.00,1.50 202.00,1.50 202.17,0.67 202.38,0.38 202.67,0.17 203.04,0.04 203.50,0.00 203.50,-10.90 202.67,-11.07 202.38,-11.28 202.17,-11.57 202.04,-11.94 202.00,-12.40 200.00,-12.40 199.83,-11.57 199.62,-11.28 199.33,-11.07 198.96,-10.94 198.50,-10.90 198.50,0.00 199.33,0.17 199.62,0.38 199.83,0.67 199.96,1.04">
        <request index="0" response="0000" foes="1000" cont="0"/>
        <request index="1" response="0000" foes="1000" cont="0"/>
        <request index="2" response="0000" foes="1000" cont="0"/>
        <request index="3" response="0111" foes="0111" cont="0"/>
    </junction>
    <junction id="N" type="dead_end" x="200.00" y="30.00" incLanes="MN_0" intLanes="" shape="202.00,30.00 200.00,30.00"/>
    <junction id="S" type="dead_end" x="200.00" y="-30.00" incLanes="" intLanes="" shape="200.00,-30.00 202.00,-30.00"/>
    <junction id="W0" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-10.90"/>

    <connection from="W" to="E" fromLane="1" toLane="1" via=":M_0_0" dir="s" state="M"/>
    <connection from="W" to="E" fromLane="2" toLane="2" via=":M_0_1" dir="s" state="M"/>
    <connection from="W" to="E" fromLane="3" toLane="3" via=":M_0_2" dir="s" state="M"/>

    <connection from=":M_0" to="E" fromLane="0" toLane="1" dir="s" state="M"/>
    <connection from=":M_0" to="E" fromLane="1" toLane="2" dir="s" state="M"/>
    <connection from=":M_0" to="E" fromLane="2" toLane="3" dir="s" state="M"/>

    <connection from=":M_c0" to=":M_w1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":M_w0" to=":M_c0" fromLane="0" toLane="0" dir="s" state="m"/>
    <connection from=":M_w0" to="MN" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":M_w1" to="E" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from="SM" to=":M_w1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from="W" to=":M_w1" fromLane="0" toLane="0" dir="s" state="M"/>
</net>
