<!-- sumo-bench-grid: the pedestrians, two walks around every junction (from an arm's middle over one
     or two crossings to another arm's middle), 120 an hour each for an hour (a personFlow is
     made whole when SUMO loads it, so it ends when the longest bench run does) -->
<routes>
    <vType id="bench-walker" vClass="pedestrian" length="0.5" width="0.5"/>
    <personFlow id="walk-NW-WN" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="NWw-NW" to="NW-NWn" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-NW-ES" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="N-NW" to="NW-W" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-N-WN" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="NW-N" to="N-Nn" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-N-ES" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="NE-N" to="N-C" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-NE-WN" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="N-NE" to="NE-NEn" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-NE-ES" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="NEe-NE" to="NE-E" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-W-WN" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="Ww-W" to="W-NW" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-W-ES" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="C-W" to="W-SW" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-C-WN" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="W-C" to="C-N" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-C-ES" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="E-C" to="C-S" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-E-WN" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="C-E" to="E-NE" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-E-ES" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="Ee-E" to="E-SE" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-SW-WN" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="SWw-SW" to="SW-W" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-SW-ES" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="S-SW" to="SW-SWs" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-S-WN" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="SW-S" to="S-C" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-S-ES" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="SE-S" to="S-Ss" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-SE-WN" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="S-SE" to="SE-E" arrivalPos="50"/>
    </personFlow>
    <personFlow id="walk-SE-ES" type="bench-walker" begin="0" end="3600" probability="0.033333" departPos="130">
        <walk from="SEe-SE" to="SE-SEs" arrivalPos="50"/>
    </personFlow>
</routes>
