"""The omniscient expert: the Park-Kuipers law, the near-goal law, the planner round the station,
the search on a blank scan, and the named experts. Pure numpy over poses; imports only `world`."""
