# The paper's mission study on WeedMap field 000: the quadtree against the Voronoi
# representation, each flown with the paper's planner from 10 random start points with the
# paper's 2400 s battery.
#   weedmap-agent sweep examples/sweeps/paper_mission_study.yaml
#   weedmap-agent report sweeps/paper_mission_study
name: paper_mission_study
base: ../missions/paper.yaml
axes:
  representation.kind: [quadtree, voronoi]
starts: {random: 10, seed: 0}
run_timeout_s: 3600
