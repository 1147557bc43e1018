<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 08/28/13 08:35:45 by SUMO netconvert Version 0.18.0
<?xml version="1.0" encoding="UTF-8"?>

<configuration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="https://sumo.sf.net/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="data/input_nodes.nod.xml"/>
        <edge-files value="data/input_edges.edg.xml"/>
        <connection-files value="data/input_connections.con.xml"/>
    </input>

    <output>
        <output-file value="data/rilsa1.net.xml"/>
    </output>

    <processing>
        <no-turnarounds value="true"/>
    </processing>

    <report>
        <verbose value="true"/>
    </report>

</configuration>
-->

<net version="0.13" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="https://sumo.sf.net/xsd/net_file.xsd">

    <location netOffset="500.00,500.00" convBoundary="0.00,0.00,1000.00,1000.00" origBoundary="-500.00,-500.00,500.00,500.00" projParameter="!"/>

    <edge id=":0_0" function="internal">
        <lane id=":0_0_0" index="0" speed="13.90" length="7.85" shape="495.05,508.05 494.86,505.25 494.28,503.25 493.31,502.05 491.95,501.65"/>
    </edge>
    <edge id=":0_1" function="internal">
        <lane id=":0_1_0" index="0" speed="13.90" length="16.51" shape="495.05,508.05 495.57,502.77 496.70,498.79 497.83,495.42 498.35,491.95"/>
    </edge>
    <edge id=":0_2" function="internal">
        <lane id=":0_2_0" index="0" speed="13.90" length="4.74" shape="498.35,508.05 498.96,503.81 499.19,503.41"/>
    </edge>
    <edge id=":0_12" function="internal">
        <lane id=":0_12_0" index="0" speed="13.90" length="10.90" shape="499.19,503.41 500.78,500.77 503.81,498.96 508.05,498.35"/>
    </edge>
    <edge id=":0_3" function="internal">
        <lane id=":0_3_0" index="0" speed="13.90" length="7.85" shape="508.05,504.95 505.25,505.14 503.25,505.72 502.05,506.69 501.65,508.05"/>
    </edge>
    <edge id=":0_4" function="internal">
        <lane id=":0_4_0" index="0" speed="13.90" length="16.51" shape="508.05,504.95 502.77,504.43 498.79,503.30 495.42,502.17 491.95,501.65"/>
    </edge>
    <edge id=":0_5" function="internal">
        <lane id=":0_5_0" index="0" speed="13.90" length="4.74" shape="508.05,501.65 503.81,501.04 503.41,500.81"/>
    </edge>
    <edge id=":0_13" function="internal">
        <lane id=":0_13_0" index="0" speed="13.90" length="10.90" shape="503.41,500.81 500.77,499.22 498.96,496.19 498.35,491.95"/>
    </edge>
    <edge id=":0_6" function="internal">
        <lane id=":0_6_0" index="0" speed="13.90" length="7.85" shape="504.95,491.95 505.14,494.75 505.72,496.75 506.69,497.95 508.05,498.35"/>
    </edge>
    <edge id=":0_7" function="internal">
        <lane id=":0_7_0" index="0" speed="13.90" length="16.51" shape="504.95,491.95 504.43,497.23 503.30,501.21 502.17,504.58 501.65,508.05"/>
    </edge>
    <edge id=":0_8" function="internal">
        <lane id=":0_8_0" index="0" speed="13.90" length="4.74" shape="501.65,491.95 501.04,496.19 500.81,496.59"/>
    </edge>
    <edge id=":0_14" function="internal">
        <lane id=":0_14_0" index="0" speed="13.90" length="10.90" shape="500.81,496.59 499.22,499.23 496.19,501.04 491.95,501.65"/>
    </edge>
    <edge id=":0_9" function="internal">
        <lane id=":0_9_0" index="0" speed="13.90" length="7.85" shape="491.95,495.05 494.75,494.86 496.75,494.28 497.95,493.31 498.35,491.95"/>
    </edge>
    <edge id=":0_10" function="internal">
        <lane id=":0_10_0" index="0" speed="13.90" length="16.51" shape="491.95,495.05 497.23,495.57 501.21,496.70 504.58,497.83 508.05,498.35"/>
    </edge>
    <edge id=":0_11" function="internal">
        <lane id=":0_11_0" index="0" speed="13.90" length="4.74" shape="491.95,498.35 496.19,498.96 496.59,499.19"/>
    </edge>
    <edge id=":0_15" function="internal">
        <lane id=":0_15_0" index="0" speed="13.90" length="10.90" shape="496.59,499.19 499.23,500.78 501.04,503.81 501.65,508.05"/>
    </edge>

    <edge id="em" from="e" to="0" priority="-1">
        <lane id="em_0" index="0" speed="13.90" length="491.95" shape="1000.00,504.95 508.05,504.95"/>
        <lane id="em_1" index="1" speed="13.90" length="491.95" shape="1000.00,501.65 508.05,501.65"/>
    </edge>
    <edge id="me" from="0" to="e" priority="-1">
        <lane id="me_0" index="0" speed="13.90" length="491.95" shape="508.05,498.35 1000.00,498.35"/>
    </edge>
    <edge id="mn" from="0" to="n" priority="-1">
        <lane id="mn_0" index="0" speed="13.90" length="491.95" shape="501.65,508.05 501.65,1000.00"/>
    </edge>
    <edge id="ms" from="0" to="s" priority="-1">
        <lane id="ms_0" index="0" speed="13.90" length="491.95" shape="498.35,491.95 498.35,0.00"/>
    </edge>
    <edge id="mw" from="0" to="w" priority="-1">
        <lane id="mw_0" index="0" speed="13.90" length="491.95" shape="491.95,501.65 0.00,501.65"/>
    </edge>
    <edge id="nm" from="n" to="0" priority="-1">
        <lane id="nm_0" index="0" speed="13.90" length="491.95" shape="495.05,1000.00 495.05,508.05"/>
        <lane id="nm_1" index="1" speed="13.90" length="491.95" shape="498.35,1000.00 498.35,508.05"/>
    </edge>
    <edge id="sm" from="s" to="0" priority="-1">
        <lane id="sm_0" index="0" speed="13.90" length="491.95" shape="504.95,0.00 504.95,491.95"/>
        <lane id="sm_1" index="1" speed="13.90" length="491.95" shape="501.65,0.00 501.65,491.95"/>
    </edge>
    <edge id="wm" from="w" to="0" priority="-1">
        <lane id="wm_0" index="0" speed="13.90" length="491.95" shape="0.00,495.05 491.95,495.05"/>
        <lane id="wm_1" index="1" speed="13.90" length="491.95" shape="0.00,498.35 491.95,498.35"/>
    </edge>

    <tlLogic id="0" type="static" programID="0" offset="0">
        <phase duration="31" state="rrrGGgrrrGGg"/>
        <phase duration="4" state="rrryygrrryyg"/>
        <phase duration="6" state="rrrrrGrrrrrG"/>
        <phase duration="4" state="rrrrryrrrrry"/>
        <phase duration="31" state="GGgrrrGGgrrr"/>
        <phase duration="4" state="yygrrryygrrr"/>
        <phase duration="6" state="rrGrrrrrGrrr"/>
        <phase duration="4" state="rryrrrrryrrr"/>
    </tlLogic>

    <junction id="0" type="traffic_light" x="500.00" y="500.00" incLanes="nm_0 nm_1 em_0 em_1 sm_0 sm_1 wm_0 wm_1" intLanes=":0_0_0 :0_1_0 :0_12_0 :0_3_0 :0_4_0 :0_13_0 :0_6_0 :0_7_0 :0_14_0 :0_9_0 :0_10_0 :0_15_0" shape="493.45,508.05 503.25,508.05 508.05,506.55 508.05,496.75 506.55,491.95 496.75,491.95 491.95,493.45 491.95,503.25">
        <request index="0" response="000000000000" foes="000100010000" cont="0"/>
        <request index="1" response="000000000000" foes="111100110000" cont="0"/>
        <request index="2" response="000011000000" foes="110011110000" cont="1"/>
        <request index="3" response="000010000000" foes="100010000000" cont="0"/>
        <request index="4" response="000110000111" foes="100110000111" cont="0"/>
        <request index="5" response="011110000110" foes="011110000110" cont="1"/>
        <request index="6" response="000000000000" foes="010000000100" cont="0"/>
        <request index="7" response="000000000000" foes="110000111100" cont="0"/>
        <request index="8" response="000000000011" foes="110000110011" cont="1"/>
        <request index="9" response="000000000010" foes="000000100010" cont="0"/>
        <request index="10" response="000111000110" foes="000111100110" cont="0"/>
        <request index="11" response="000110011110" foes="000110011110" cont="1"/>
    </junction>
    <junction id="e" type="dead_end" x="1000.00" y="500.00" incLanes="me_0" intLanes="" shape="1000.00,500.05 1000.00,506.55 1000.00,496.75 1000.00,499.95"/>
    <junction id="n" type="dead_end" x="500.00" y="1000.00" incLanes="mn_0" intLanes="" shape="499.95,1000.00 493.45,1000.00 503.25,1000.00 500.05,1000.00"/>
    <junction id="s" type="dead_end" x="500.00" y="0.00" incLanes="ms_0" intLanes="" shape="500.05,-0.00 506.55,-0.00 496.75,0.00 499.95,0.00"/>
    <junction id="w" type="dead_end" x="0.00" y="500.00" incLanes="mw_0" intLanes="" shape="-0.00,499.95 -0.00,493.45 0.00,503.25 0.00,500.05"/>

    <junction id=":0_12_0" type="internal" x="499.19" y="503.41" incLanes=":0_2_0 sm_0" intLanes=":0_4_0 :0_5_0 :0_6_0 :0_7_0 :0_10_0 :0_11_0"/>
    <junction id=":0_13_0" type="internal" x="503.41" y="500.81" incLanes=":0_5_0 nm_0 sm_0 wm_0" intLanes=":0_1_0 :0_2_0 :0_7_0 :0_8_0 :0_9_0 :0_10_0"/>
    <junction id=":0_14_0" type="internal" x="500.81" y="496.59" incLanes=":0_8_0 nm_0" intLanes=":0_0_0 :0_1_0 :0_4_0 :0_5_0 :0_10_0 :0_11_0"/>
    <junction id=":0_15_0" type="internal" x="496.59" y="499.19" incLanes=":0_11_0 em_0 nm_0 sm_0" intLanes=":0_1_0 :0_2_0 :0_3_0 :0_4_0 :0_7_0 :0_8_0"/>

    <connection from="em" to="mn" fromLane="0" toLane="0" via=":0_3_0" tl="0" linkIndex="3" dir="r" state="o"/>
    <connection from="em" to="mw" fromLane="0" toLane="0" via=":0_4_0" tl="0" linkIndex="4" dir="s" state="o"/>
    <connection from="em" to="ms" fromLane="1" toLane="0" via=":0_5_0" tl="0" linkIndex="5" dir="l" state="o"/>
    <connection from="nm" to="mw" fromLane="0" toLane="0" via=":0_0_0" tl="0" linkIndex="0" dir="r" state="o"/>
    <connection from="nm" to="ms" fromLane="0" toLane="0" via=":0_1_0" tl="0" linkIndex="1" dir="s" state="o"/>
    <connection from="nm" to="me" fromLane="1" toLane="0" via=":0_2_0" tl="0" linkIndex="2" dir="l" state="o"/>
    <connection from="sm" to="me" fromLane="0" toLane="0" via=":0_6_0" tl="0" linkIndex="6" dir="r" state="o"/>
    <connection from="sm" to="mn" fromLane="0" toLane="0" via=":0_7_0" tl="0" linkIndex="7" dir="s" state="o"/>
    <connection from="sm" to="mw" fromLane="1" toLane="0" via=":0_8_0" tl="0" linkIndex="8" dir="l" state="o"/>
    <connection from="wm" to="ms" fromLane="0" toLane="0" via=":0_9_0" tl="0" linkIndex="9" dir="r" state="o"/>
    <connection from="wm" to="me" fromLane="0" toLane="0" via=":0_10_0" tl="0" linkIndex="10" dir="s" state="o"/>
    <connection from="wm" to="mn" fromLane="1" toLane="0" via=":0_11_0" tl="0" linkIndex="11" dir="l" state="o"/>

    <connection from=":0_0" to="mw" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":0_1" to="ms" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":0_2" to="me" fromLane="0" toLane="0" via=":0_12_0" dir="s" state="M"/>
    <connection from=":0_12" to="me" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":0_3" to="mn" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":0_4" to="mw" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":0_5" to="ms" fromLane="0" toLane="0" via=":0_13_0" dir="s" state="M"/>
    <connection from=":0_13" to="ms" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":0_6" to="me" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":0_7" to="mn" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":0_8" to="mw" fromLane="0" toLane="0" via=":0_14_0" dir="s" state="M"/>
    <connection from=":0_14" to="mw" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":0_9" to="ms" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":0_10" to="me" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":0_11" to="mn" fromLane="0" toLane="0" via=":0_15_0" dir="s" state="M"/>
    <connection from=":0_15" to="mn" fromLane="0" toLane="0" dir="s" state="M"/>

</net>
