<!-- sumo-arterial: two signalised junctions 200 m apart on an east-west road. J1 is a four-way
     junction (two lanes a way on every arm: the site's junction), J2 a T-junction with three
     lanes a way to the east and one a way to the south; a bus stop on J2's east arm. -->
<nodes>
    <node id="J1" x="0" y="0" type="traffic_light"/>
    <node id="J2" x="200" y="0" type="traffic_light"/>
    <node id="N" x="0" y="73" type="dead_end"/>
    <node id="S" x="0" y="-73" type="dead_end"/>
    <node id="W" x="-73" y="0" type="dead_end"/>
    <node id="E" x="353" y="0" type="dead_end"/>
    <node id="S2" x="200" y="-73" type="dead_end"/>
</nodes>
