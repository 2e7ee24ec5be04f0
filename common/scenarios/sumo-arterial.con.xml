<!-- sumo-arterial: netconvert's own connections; a crossing over every arm of J1 and J2 -->
<connections>
    <crossing node="J1" edges="N_in N_out" width="4.0"/>
    <crossing node="J1" edges="S_in S_out" width="4.0"/>
    <crossing node="J1" edges="W_in W_out" width="4.0"/>
    <crossing node="J1" edges="M_east M_west" width="4.0"/>
    <crossing node="J2" edges="S2_in S2_out" width="4.0"/>
    <crossing node="J2" edges="E_in E_out" width="4.0"/>
</connections>
