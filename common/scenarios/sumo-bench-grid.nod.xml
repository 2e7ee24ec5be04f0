<!-- sumo-bench-grid: a bench-only net, a 3 x 3 grid of signalised four-way junctions 200 m apart
     (two lanes a way, 3.5 m, 2 m sidewalks), with 200 m arms out of the outer ones to dead ends:
     room for the world bench's 200 vehicles and 50 pedestrians at once. C, the centre, is
     the site's junction; the others are named by compass, a dead end by its junction and
     direction (NWn: north of NW). netconvert's own junction shapes, connections and programs. -->
<nodes>
    <node id="NW" x="-200" y="200" type="traffic_light"/>
    <node id="N" x="0" y="200" type="traffic_light"/>
    <node id="NE" x="200" y="200" type="traffic_light"/>
    <node id="W" x="-200" y="0" type="traffic_light"/>
    <node id="C" x="0" y="0" type="traffic_light"/>
    <node id="E" x="200" y="0" type="traffic_light"/>
    <node id="SW" x="-200" y="-200" type="traffic_light"/>
    <node id="S" x="0" y="-200" type="traffic_light"/>
    <node id="SE" x="200" y="-200" type="traffic_light"/>
    <node id="NWn" x="-200" y="400" type="dead_end"/>
    <node id="NWw" x="-400" y="200" type="dead_end"/>
    <node id="Nn" x="0" y="400" type="dead_end"/>
    <node id="NEn" x="200" y="400" type="dead_end"/>
    <node id="NEe" x="400" y="200" type="dead_end"/>
    <node id="Ww" x="-400" y="0" type="dead_end"/>
    <node id="Ee" x="400" y="0" type="dead_end"/>
    <node id="SWs" x="-200" y="-400" type="dead_end"/>
    <node id="SWw" x="-400" y="-200" type="dead_end"/>
    <node id="Ss" x="0" y="-400" type="dead_end"/>
    <node id="SEe" x="400" y="-200" type="dead_end"/>
    <node id="SEs" x="200" y="-400" type="dead_end"/>
</nodes>
