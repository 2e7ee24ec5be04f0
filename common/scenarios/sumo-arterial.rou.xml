<!-- sumo-arterial: a bus every 90 s from the east to the west, stopping 15 s at bus-E -->
<routes>
    <vType id="arterial_bus" vClass="bus" length="12.0" width="2.5" maxSpeed="11.1" sigma="0.5"/>
    <flow id="bus-1" type="arterial_bus" from="E_in" to="W_out" begin="0" end="86400" period="90" departLane="best">
        <stop busStop="bus-E" duration="15"/>
    </flow>
</routes>
