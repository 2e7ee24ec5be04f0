<!-- sumo-arterial: the bus stop on J2's east arm, westbound, 40 m before J2 -->
<additional>
    <busStop id="bus-E" lane="E_in_1" startPos="100" endPos="125" lines="1"/>
</additional>
