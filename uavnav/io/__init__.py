"""Every file format uavnav reads or writes, once: DEMs, routes and local paths (GeoJSON), missions
(.plan, WPL), flight logs (MCAP / rosbag2), depth.mcap, the risk map (GeoTIFF, MCAP)."""
