<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-12T13:14:18.743404+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="/work/main/src/drs_torchrl/sumo_nets/lveb/lveb.nod.xml"/>
        <edge-files value="/work/main/src/drs_torchrl/sumo_nets/lveb/lveb.edg.xml"/>
        <connection-files value="/work/main/src/drs_torchrl/sumo_nets/lveb/lveb.con.xml"/>
    </input>

    <output>
        <output-file value="/work/main/src/drs_torchrl/sumo_nets/lveb/lveb.net.xml"/>
    </output>

    <processing>
        <offset.disable-normalization value="true"/>
    </processing>

    <junctions>
        <no-internal-links value="false"/>
        <no-turnarounds value="true"/>
    </junctions>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,400.00,0.00" origBoundary="0.00,0.00,400.00,0.00" projParameter="!"/>

    <edge id="AB" from="A" to="B" priority="2">
        <lane id="AB_0" index="0" speed="16.67" length="400.00" width="3.20" shape="0.00,-8.00 400.00,-8.00"/>
        <lane id="AB_1" index="1" speed="16.67" length="400.00" width="3.20" shape="0.00,-4.80 400.00,-4.80"/>
        <lane id="AB_2" index="2" speed="16.67" length="400.00" width="3.20" shape="0.00,-1.60 400.00,-1.60"/>
    </edge>

    <junction id="A" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-9.60"/>
    <junction id="B" type="dead_end" x="400.00" y="0.00" incLanes="AB_0 AB_1 AB_2" intLanes="" shape="400.00,-9.60 400.00,0.00"/>

</net>
