<!-- sumo-arterial: an edge each way per arm, lanes of 3.5 m and a 2 m sidewalk -->
<edges>
    <edge id="N_in" from="N" to="J1" numLanes="2" width="3.5" speed="13.89" priority="1" sidewalkWidth="2.0"/>
    <edge id="N_out" from="J1" to="N" numLanes="2" width="3.5" speed="13.89" priority="1" sidewalkWidth="2.0"/>
    <edge id="S_in" from="S" to="J1" numLanes="2" width="3.5" speed="13.89" priority="1" sidewalkWidth="2.0"/>
    <edge id="S_out" from="J1" to="S" numLanes="2" width="3.5" speed="13.89" priority="1" sidewalkWidth="2.0"/>
    <edge id="W_in" from="W" to="J1" numLanes="2" width="3.5" speed="13.89" priority="2" sidewalkWidth="2.0"/>
    <edge id="W_out" from="J1" to="W" numLanes="2" width="3.5" speed="13.89" priority="2" sidewalkWidth="2.0"/>
    <edge id="M_east" from="J1" to="J2" numLanes="2" width="3.5" speed="13.89" priority="2" sidewalkWidth="2.0"/>
    <edge id="M_west" from="J2" to="J1" numLanes="2" width="3.5" speed="13.89" priority="2" sidewalkWidth="2.0"/>
    <edge id="E_in" from="E" to="J2" numLanes="3" width="3.5" speed="13.89" priority="2" sidewalkWidth="2.0"/>
    <edge id="E_out" from="J2" to="E" numLanes="3" width="3.5" speed="13.89" priority="2" sidewalkWidth="2.0"/>
    <edge id="S2_in" from="S2" to="J2" numLanes="1" width="3.5" speed="11.11" priority="1" sidewalkWidth="2.0"/>
    <edge id="S2_out" from="J2" to="S2" numLanes="1" width="3.5" speed="11.11" priority="1" sidewalkWidth="2.0"/>
</edges>
