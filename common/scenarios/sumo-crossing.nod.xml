<!-- sumo-crossing: the built-in four-way junction (two lanes a way, 3.5 m, 60 m arms), signalised:
     one phase per approach (tlLayout incoming: a protected left turn), crossings when no stream crosses them.
     Written by common.sitenet.write_plain_xml; netconvert makes the net at first use. -->
<nodes>
    <node id="C" x="0" y="0" type="traffic_light" tlLayout="incoming" shape="-7.0000,13.0000 -7.1153,11.8295 -7.4567,10.7039 -8.0112,9.6666 -8.7574,8.7574 -9.6666,8.0112 -10.7039,7.4567 -11.8295,7.1153 -13.0000,7.0000 -13.0000,-7.0000 -11.8295,-7.1153 -10.7039,-7.4567 -9.6666,-8.0112 -8.7574,-8.7574 -8.0112,-9.6666 -7.4567,-10.7039 -7.1153,-11.8295 -7.0000,-13.0000 7.0000,-13.0000 7.1153,-11.8295 7.4567,-10.7039 8.0112,-9.6666 8.7574,-8.7574 9.6666,-8.0112 10.7039,-7.4567 11.8295,-7.1153 13.0000,-7.0000 13.0000,7.0000 11.8295,7.1153 10.7039,7.4567 9.6666,8.0112 8.7574,8.7574 8.0112,9.6666 7.4567,10.7039 7.1153,11.8295 7.0000,13.0000"/>
    <node id="N" x="0.0000" y="73.0000" type="dead_end"/>
    <node id="E" x="73.0000" y="0.0000" type="dead_end"/>
    <node id="S" x="0.0000" y="-73.0000" type="dead_end"/>
    <node id="W" x="-73.0000" y="0.0000" type="dead_end"/>
</nodes>
