<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-12T13:14:18.607892+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="/work/main/src/drs_torchrl/sumo_nets/ij/ij.nod.xml"/>
        <edge-files value="/work/main/src/drs_torchrl/sumo_nets/ij/ij.edg.xml"/>
        <connection-files value="/work/main/src/drs_torchrl/sumo_nets/ij/ij.con.xml"/>
    </input>

    <output>
        <output-file value="/work/main/src/drs_torchrl/sumo_nets/ij/ij.net.xml"/>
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

    <location netOffset="0.00,0.00" convBoundary="-200.00,-150.00,200.00,150.00" origBoundary="-200.00,-150.00,200.00,150.00" projParameter="!"/>

    <edge id=":C_0" function="internal">
        <lane id=":C_0_0" index="0" disallow="pedestrian" speed="6.51" length="9.03" width="3.20" shape="-1.60,10.40 -1.95,7.95 -3.00,6.20 -4.75,5.15 -7.20,4.80"/>
    </edge>
    <edge id=":C_1" function="internal">
        <lane id=":C_1_0" index="0" disallow="pedestrian" speed="11.11" length="20.80" width="3.20" shape="-1.60,10.40 -1.60,-10.40"/>
    </edge>
    <edge id=":C_2" function="internal">
        <lane id=":C_2_0" index="0" disallow="pedestrian" speed="8.67" length="16.85" width="3.20" shape="-1.60,10.40 -1.05,5.15 0.60,1.40 3.35,-0.85 7.20,-1.60"/>
    </edge>
    <edge id=":C_3" function="internal">
        <lane id=":C_3_0" index="0" disallow="pedestrian" speed="6.51" length="5.92" width="3.20" shape="7.20,4.80 4.75,5.15 3.00,6.20 2.28,7.40"/>
    </edge>
    <edge id=":C_4" function="internal">
        <lane id=":C_4_0" index="0" disallow="pedestrian" speed="13.89" length="14.40" width="3.20" shape="7.20,4.80 -7.20,4.80"/>
        <lane id=":C_4_1" index="1" disallow="pedestrian" speed="13.89" length="14.40" width="3.20" shape="7.20,1.60 -7.20,1.60"/>
    </edge>
    <edge id=":C_6" function="internal">
        <lane id=":C_6_0" index="0" disallow="pedestrian" speed="8.67" length="3.71" width="3.20" shape="7.20,1.60 3.56,0.89"/>
    </edge>
    <edge id=":C_14" function="internal">
        <lane id=":C_14_0" index="0" disallow="pedestrian" speed="6.51" length="3.12" width="3.20" shape="2.28,7.40 1.95,7.95 1.60,10.40"/>
    </edge>
    <edge id=":C_15" function="internal">
        <lane id=":C_15_0" index="0" disallow="pedestrian" speed="8.67" length="13.14" width="3.20" shape="3.56,0.89 3.35,0.85 0.60,-1.40 -1.05,-5.15 -1.60,-10.40"/>
    </edge>
    <edge id=":C_7" function="internal">
        <lane id=":C_7_0" index="0" disallow="pedestrian" speed="6.51" length="9.03" width="3.20" shape="1.60,-10.40 1.95,-7.95 3.00,-6.20 4.75,-5.15 7.20,-4.80"/>
    </edge>
    <edge id=":C_8" function="internal">
        <lane id=":C_8_0" index="0" disallow="pedestrian" speed="11.11" length="20.80" width="3.20" shape="1.60,-10.40 1.60,10.40"/>
    </edge>
    <edge id=":C_9" function="internal">
        <lane id=":C_9_0" index="0" disallow="pedestrian" speed="8.67" length="16.85" width="3.20" shape="1.60,-10.40 1.05,-5.15 -0.60,-1.40 -3.35,0.85 -7.20,1.60"/>
    </edge>
    <edge id=":C_10" function="internal">
        <lane id=":C_10_0" index="0" disallow="pedestrian" speed="6.51" length="5.92" width="3.20" shape="-7.20,-4.80 -4.75,-5.15 -3.00,-6.20 -2.28,-7.40"/>
    </edge>
    <edge id=":C_11" function="internal">
        <lane id=":C_11_0" index="0" disallow="pedestrian" speed="13.89" length="14.40" width="3.20" shape="-7.20,-4.80 7.20,-4.80"/>
        <lane id=":C_11_1" index="1" disallow="pedestrian" speed="13.89" length="14.40" width="3.20" shape="-7.20,-1.60 7.20,-1.60"/>
    </edge>
    <edge id=":C_13" function="internal">
        <lane id=":C_13_0" index="0" disallow="pedestrian" speed="8.67" length="3.71" width="3.20" shape="-7.20,-1.60 -3.56,-0.89"/>
    </edge>
    <edge id=":C_16" function="internal">
        <lane id=":C_16_0" index="0" disallow="pedestrian" speed="6.51" length="3.12" width="3.20" shape="-2.28,-7.40 -1.95,-7.95 -1.60,-10.40"/>
    </edge>
    <edge id=":C_17" function="internal">
        <lane id=":C_17_0" index="0" disallow="pedestrian" speed="8.67" length="13.14" width="3.20" shape="-3.56,-0.89 -3.35,-0.85 -0.60,1.40 1.05,5.15 1.60,10.40"/>
    </edge>
    <edge id=":C_c0" function="crossing" crossingEdges="CN NC">
        <lane id=":C_c0_0" index="0" allow="pedestrian" speed="2.78" length="6.40" width="3.00" shape="3.20,8.90 -3.20,8.90" outlineShape="3.20,10.40 -3.20,10.40 -3.31,9.18 -3.64,8.18 -4.20,7.40 4.20,7.40 3.64,8.18 3.31,9.18"/>
    </edge>
    <edge id=":C_c1" function="crossing" crossingEdges="CE EC">
        <lane id=":C_c1_0" index="0" allow="pedestrian" speed="2.78" length="12.80" width="3.00" shape="5.70,-6.40 5.70,6.40" outlineShape="7.20,-6.50 7.20,6.50 5.98,6.51 4.98,6.84 4.20,7.40 4.20,-7.40 4.98,-6.84 5.98,-6.51"/>
    </edge>
    <edge id=":C_c2" function="crossing" crossingEdges="CS SC">
        <lane id=":C_c2_0" index="0" allow="pedestrian" speed="2.78" length="6.40" width="3.00" shape="-3.20,-8.90 3.20,-8.90" outlineShape="-3.20,-10.40 3.20,-10.40 3.31,-9.18 3.64,-8.18 4.20,-7.40 -4.20,-7.40 -3.64,-8.18 -3.31,-9.18"/>
    </edge>
    <edge id=":C_w0" function="walkingarea">
        <lane id=":C_w0_0" index="0" allow="pedestrian" speed="2.78" length="3.44" width="3.00" shape="-7.20,6.40 -7.20,8.40 -5.20,10.40 -3.20,10.40 -3.31,9.18 -3.64,8.18 -4.20,7.40 -4.98,6.84 -5.98,6.51"/>
    </edge>
    <edge id=":C_w1" function="walkingarea">
        <lane id=":C_w1_0" index="0" allow="pedestrian" speed="2.78" length="3.32" width="3.00" shape="3.20,10.40 5.20,10.40 7.20,8.40 7.20,6.40 5.98,6.51 4.98,6.84 4.20,7.40 3.64,8.18 3.31,9.18"/>
    </edge>
    <edge id=":C_w2" function="walkingarea">
        <lane id=":C_w2_0" index="0" allow="pedestrian" speed="2.78" length="3.32" width="3.00" shape="7.20,-6.40 7.20,-8.40 5.20,-10.40 3.20,-10.40 3.31,-9.18 3.64,-8.18 4.20,-7.40 4.98,-6.84 5.98,-6.51"/>
    </edge>
    <edge id=":C_w3" function="walkingarea">
        <lane id=":C_w3_0" index="0" allow="pedestrian" speed="2.78" length="3.44" width="3.00" shape="-3.20,-10.40 -5.20,-10.40 -7.20,-8.40 -7.20,-6.40 -5.98,-6.51 -4.98,-6.84 -4.20,-7.40 -3.64,-8.18 -3.31,-9.18"/>
    </edge>
    <edge id=":E_w0" function="walkingarea">
        <lane id=":E_w0_0" index="0" allow="pedestrian" speed="2.78" length="14.80" width="2.00" shape="200.00,6.40 200.00,8.40 200.00,-8.40 200.00,-6.40"/>
    </edge>
    <edge id=":N_w0" function="walkingarea">
        <lane id=":N_w0_0" index="0" allow="pedestrian" speed="2.78" length="8.40" width="2.00" shape="-3.20,150.00 -5.20,150.00 5.20,150.00 3.20,150.00"/>
    </edge>
    <edge id=":S_w0" function="walkingarea">
        <lane id=":S_w0_0" index="0" allow="pedestrian" speed="2.78" length="8.40" width="2.00" shape="3.20,-150.00 5.20,-150.00 -5.20,-150.00 -3.20,-150.00"/>
    </edge>
    <edge id=":W_w0" function="walkingarea">
        <lane id=":W_w0_0" index="0" allow="pedestrian" speed="2.78" length="14.80" width="2.00" shape="-200.00,-6.40 -200.00,-8.40 -200.00,8.40 -200.00,6.40"/>
    </edge>

    <edge id="CE" from="C" to="E" priority="3">
        <lane id="CE_0" index="0" allow="pedestrian" speed="13.89" length="192.80" width="2.00" shape="7.20,-7.40 200.00,-7.40"/>
        <lane id="CE_1" index="1" disallow="pedestrian" speed="13.89" length="192.80" width="3.20" shape="7.20,-4.80 200.00,-4.80"/>
        <lane id="CE_2" index="2" disallow="pedestrian" speed="13.89" length="192.80" width="3.20" shape="7.20,-1.60 200.00,-1.60"/>
    </edge>
    <edge id="CN" from="C" to="N" priority="1">
        <lane id="CN_0" index="0" allow="pedestrian" speed="11.11" length="139.60" width="2.00" shape="4.20,10.40 4.20,150.00"/>
        <lane id="CN_1" index="1" disallow="pedestrian" speed="11.11" length="139.60" width="3.20" shape="1.60,10.40 1.60,150.00"/>
    </edge>
    <edge id="CS" from="C" to="S" priority="1">
        <lane id="CS_0" index="0" allow="pedestrian" speed="11.11" length="139.60" width="2.00" shape="-4.20,-10.40 -4.20,-150.00"/>
        <lane id="CS_1" index="1" disallow="pedestrian" speed="11.11" length="139.60" width="3.20" shape="-1.60,-10.40 -1.60,-150.00"/>
    </edge>
    <edge id="CW" from="C" to="W" priority="3">
        <lane id="CW_0" index="0" allow="pedestrian" speed="13.89" length="192.80" width="2.00" shape="-7.20,7.40 -200.00,7.40"/>
        <lane id="CW_1" index="1" disallow="pedestrian" speed="13.89" length="192.80" width="3.20" shape="-7.20,4.80 -200.00,4.80"/>
        <lane id="CW_2" index="2" disallow="pedestrian" speed="13.89" length="192.80" width="3.20" shape="-7.20,1.60 -200.00,1.60"/>
    </edge>
    <edge id="EC" from="E" to="C" priority="3">
        <lane id="EC_0" index="0" allow="pedestrian" speed="13.89" length="192.80" width="2.00" shape="200.00,7.40 7.20,7.40"/>
        <lane id="EC_1" index="1" disallow="pedestrian" speed="13.89" length="192.80" width="3.20" shape="200.00,4.80 7.20,4.80"/>
        <lane id="EC_2" index="2" disallow="pedestrian" speed="13.89" length="192.80" width="3.20" shape="200.00,1.60 7.20,1.60"/>
    </edge>
    <edge id="NC" from="N" to="C" priority="1">
        <lane id="NC_0" index="0" allow="pedestrian" speed="11.11" length="139.60" width="2.00" shape="-4.20,150.00 -4.20,10.40"/>
        <lane id="NC_1" index="1" disallow="pedestrian" speed="11.11" length="139.60" width="3.20" shape="-1.60,150.00 -1.60,10.40"/>
    </edge>
    <edge id="SC" from="S" to="C" priority="1">
        <lane id="SC_0" index="0" allow="pedestrian" speed="11.11" length="139.60" width="2.00" shape="4.20,-150.00 4.20,-10.40"/>
        <lane id="SC_1" index="1" disallow="pedestrian" speed="11.11" length="139.60" width="3.20" shape="1.60,-150.00 1.60,-10.40"/>
    </edge>
    <edge id="WC" from="W" to="C" priority="3">
        <lane id="WC_0" index="0" allow="pedestrian" speed="13.89" length="192.80" width="2.00" shape="-200.00,-7.40 -7.20,-7.40"/>
        <lane id="WC_1" index="1" disallow="pedestrian" speed="13.89" length="192.80" width="3.20" shape="-200.00,-4.80 -7.20,-4.80"/>
        <lane id="WC_2" index="2" disallow="pedestrian" speed="13.89" length="192.80" width="3.20" shape="-200.00,-1.60 -7.20,-1.60"/>
    </edge>

    <junction id="C" type="priority" x="0.00" y="0.00" incLanes="NC_0 NC_1 EC_0 EC_1 EC_2 SC_0 SC_1 WC_0 WC_1 WC_2 :C_w1_0 :C_w2_0 :C_w3_0" intLanes=":C_0_0 :C_1_0 :C_2_0 :C_14_0 :C_4_0 :C_4_1 :C_15_0 :C_7_0 :C_8_0 :C_9_0 :C_16_0 :C_11_0 :C_11_1 :C_17_0 :C_c0_0 :C_c1_0 :C_c2_0" shape="-5.20,10.40 5.20,10.40 5.42,9.29 5.70,8.90 6.09,8.62 6.59,8.46 7.20,8.40 7.20,-8.40 6.09,-8.62 5.70,-8.90 5.42,-9.29 5.26,-9.79 5.20,-10.40 -5.20,-10.40 -5.42,-9.29 -5.70,-8.90 -6.09,-8.62 -6.59,-8.46 -7.20,-8.40 -7.20,8.40 -6.09,8.62 -5.70,8.90 -5.42,9.29 -5.26,9.79">
        <request index="0"  response="00100000000110000" foes="00100000000110000" cont="0"/>
        <request index="1"  response="10111110001110000" foes="10111111001110000" cont="0"/>
        <request index="2"  response="01111100101110000" foes="01111100101110000" cont="0"/>
        <request index="3"  response="00100000000000000" foes="01110000100000000" cont="1"/>
        <request index="4"  response="00000000000000000" foes="01010001100000111" cont="0"/>
        <request index="5"  response="00000000000000000" foes="01010001100000111" cont="0"/>
        <request index="6"  response="10001110000000000" foes="11001111100000110" cont="1"/>
        <request index="7"  response="11001100000000000" foes="11001100000000000" cont="0"/>
        <request index="8"  response="10111100001111000" foes="10111100001111100" cont="0"/>
        <request index="9"  response="10011100001110010" foes="10011100001110010" cont="0"/>
        <request index="10" response="10000000000000000" foes="10000000001000010" cont="1"/>
        <request index="11" response="00000000000000000" foes="01000001111000110" cont="0"/>
        <request index="12" response="00000000000000000" foes="01000001111000110" cont="0"/>
        <request index="13" response="00100000000111000" foes="00100001100111110" cont="1"/>
        <request index="14" response="00000000000000000" foes="00010000100001111" cont="0"/>
        <request index="15" response="00001100001111000" foes="00001100011111100" cont="0"/>
        <request index="16" response="00000000000000000" foes="00000011111000010" cont="0"/>
    </junction>
    <junction id="E" type="dead_end" x="200.00" y="0.00" incLanes="CE_0 CE_1 CE_2" intLanes="" shape="200.00,0.00 200.00,-8.40 200.00,0.00"/>
    <junction id="N" type="dead_end" x="0.00" y="150.00" incLanes="CN_0 CN_1" intLanes="" shape="0.00,150.00 5.20,150.00 0.00,150.00"/>
    <junction id="S" type="dead_end" x="0.00" y="-150.00" incLanes="CS_0 CS_1" intLanes="" shape="0.00,-150.00 -5.20,-150.00 0.00,-150.00"/>
    <junction id="W" type="dead_end" x="-200.00" y="0.00" incLanes="CW_0 CW_1 CW_2" intLanes="" shape="-200.00,0.00 -200.00,8.40 -200.00,0.00"/>

    <junction id=":C_14_0" type="internal" x="2.28" y="7.40" incLanes=":C_3_0" intLanes=":C_8_0 :C_13_0 :C_c0_0 :C_c1_0"/>
    <junction id=":C_15_0" type="internal" x="3.56" y="0.89" incLanes=":C_6_0 WC_1 WC_2" intLanes=":C_1_0 :C_2_0 :C_8_0 :C_9_0 :C_10_0 :C_11_0 :C_11_1 :C_c1_0 :C_c2_0"/>
    <junction id=":C_16_0" type="internal" x="-2.28" y="-7.40" incLanes=":C_10_0" intLanes=":C_1_0 :C_6_0 :C_c2_0"/>
    <junction id=":C_17_0" type="internal" x="-3.56" y="-0.89" incLanes=":C_13_0 EC_1 EC_2" intLanes=":C_1_0 :C_2_0 :C_3_0 :C_4_0 :C_4_1 :C_8_0 :C_9_0 :C_c0_0"/>

    <connection from="EC" to="CN" fromLane="1" toLane="1" via=":C_3_0" dir="r" state="m"/>
    <connection from="EC" to="CW" fromLane="1" toLane="1" via=":C_4_0" dir="s" state="M"/>
    <connection from="EC" to="CW" fromLane="2" toLane="2" via=":C_4_1" dir="s" state="M"/>
    <connection from="EC" to="CS" fromLane="2" toLane="1" via=":C_6_0" dir="l" state="m"/>
    <connection from="NC" to="CW" fromLane="1" toLane="1" via=":C_0_0" dir="r" state="m"/>
    <connection from="NC" to="CS" fromLane="1" toLane="1" via=":C_1_0" dir="s" state="m"/>
    <connection from="NC" to="CE" fromLane="1" toLane="2" via=":C_2_0" dir="l" state="m"/>
    <connection from="SC" to="CE" fromLane="1" toLane="1" via=":C_7_0" dir="r" state="m"/>
    <connection from="SC" to="CN" fromLane="1" toLane="1" via=":C_8_0" dir="s" state="m"/>
    <connection from="SC" to="CW" fromLane="1" toLane="2" via=":C_9_0" dir="l" state="m"/>
    <connection from="WC" to="CS" fromLane="1" toLane="1" via=":C_10_0" dir="r" state="m"/>
    <connection from="WC" to="CE" fromLane="1" toLane="1" via=":C_11_0" dir="s" state="M"/>
    <connection from="WC" to="CE" fromLane="2" toLane="2" via=":C_11_1" dir="s" state="M"/>
    <connection from="WC" to="CN" fromLane="2" toLane="1" via=":C_13_0" dir="l" state="m"/>

    <connection from=":C_0" to="CW" fromLane="0" toLane="1" dir="r" state="M"/>
    <connection from=":C_1" to="CS" fromLane="0" toLane="1" dir="s" state="M"/>
    <connection from=":C_2" to="CE" fromLane="0" toLane="2" dir="l" state="M"/>
    <connection from=":C_3" to="CN" fromLane="0" toLane="1" via=":C_14_0" dir="r" state="m"/>
    <connection from=":C_14" to="CN" fromLane="0" toLane="1" dir="r" state="m"/>
    <connection from=":C_4" to="CW" fromLane="0" toLane="1" dir="s" state="M"/>
    <connection from=":C_4" to="CW" fromLane="1" toLane="2" dir="s" state="M"/>
    <connection from=":C_6" to="CS" fromLane="0" toLane="1" via=":C_15_0" dir="l" state="m"/>
    <connection from=":C_15" to="CS" fromLane="0" toLane="1" dir="l" state="m"/>
    <connection from=":C_7" to="CE" fromLane="0" toLane="1" dir="r" state="M"/>
    <connection from=":C_8" to="CN" fromLane="0" toLane="1" dir="s" state="M"/>
    <connection from=":C_9" to="CW" fromLane="0" toLane="2" dir="l" state="M"/>
    <connection from=":C_10" to="CS" fromLane="0" toLane="1" via=":C_16_0" dir="r" state="m"/>
    <connection from=":C_16" to="CS" fromLane="0" toLane="1" dir="r" state="m"/>
    <connection from=":C_11" to="CE" fromLane="0" toLane="1" dir="s" state="M"/>
    <connection from=":C_11" to="CE" fromLane="1" toLane="2" dir="s" state="M"/>
    <connection from=":C_13" to="CN" fromLane="0" toLane="1" via=":C_17_0" dir="l" state="m"/>
    <connection from=":C_17" to="CN" fromLane="0" toLane="1" dir="l" state="m"/>

    <connection from=":C_c0" to=":C_w0" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_c1" to=":C_w1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_c2" to=":C_w2" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_w0" to="CW" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from="NC" to=":C_w0" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_w1" to=":C_c0" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_w1" to="CN" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from="EC" to=":C_w1" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_w2" to=":C_c1" fromLane="0" toLane="0" dir="s" state="m"/>
    <connection from=":C_w2" to="CE" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from="SC" to=":C_w2" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_w3" to=":C_c2" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_w3" to="CS" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from="WC" to=":C_w3" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":E_w0" to="EC" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from="CE" to=":E_w0" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":N_w0" to="NC" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from="CN" to=":N_w0" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":S_w0" to="SC" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from="CS" to=":S_w0" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":W_w0" to="WC" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from="CW" to=":W_w0" fromLane="0" toLane="0" dir="s" state="M"/>
</net>
