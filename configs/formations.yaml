# Custom formations: offsets in the formation's body frame (x right, y forward), metres.
# Load with cvpf.formation_offsets("custom", n, 0.0, heading_deg, custom=offsets);
# the library rotates them to the heading and moves their centroid to the origin.
formations:
  diamond4:
    heading_deg: 0.0
    offsets: [[0.0, 8.0], [-8.0, 0.0], [8.0, 0.0], [0.0, -8.0]]
  arrow5:
    heading_deg: 45.0
    offsets: [[0.0, 10.0], [-7.0, 3.0], [7.0, 3.0], [-7.0, -5.0], [7.0, -5.0]]
