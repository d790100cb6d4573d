//! The flight site: the geofence box P0 must stay in.

use super::error::{ordered, parse_toml, DescError};
use serde::Deserialize;

/// A validated site.
#[derive(Debug, Clone, PartialEq)]
pub struct Site {
    pub name: String,
    /// Geofence corners in the world frame (NED) [m].
    pub geofence_min: [f64; 3],
    pub geofence_max: [f64; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SiteFile {
    name: String,
    geofence_min: [f64; 3],
    geofence_max: [f64; 3],
}

impl Site {
    pub fn from_toml(text: &str) -> Result<Self, DescError> {
        let f: SiteFile = parse_toml(text)?;
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            ordered(
                &format!("geofence_min[{k}] ({axis})"),
                f.geofence_min[k],
                &format!("geofence_max[{k}] ({axis})"),
                f.geofence_max[k],
            )?;
        }
        Ok(Self {
            name: f.name,
            geofence_min: f.geofence_min,
            geofence_max: f.geofence_max,
        })
    }

    /// The site as a site file that [`Self::from_toml`] reads back exactly (what a record keeps).
    pub fn to_toml(&self) -> String {
        let [a, b, c] = self.geofence_min;
        let [d, e, f] = self.geofence_max;
        format!(
            "name = {:?}\ngeofence_min = [{a:?}, {b:?}, {c:?}]\ngeofence_max = [{d:?}, {e:?}, {f:?}]\n",
            self.name
        )
    }

    /// True when `p` [m] is inside the box.
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|k| p[k] >= self.geofence_min[k] && p[k] <= self.geofence_max[k])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lab_site_parses_and_bad_boxes_are_named() {
        let s = Site::from_toml(include_str!("../../assets/sites/lab.toml")).unwrap();
        assert!(s.contains([0.0, 0.0, -1.0]) && !s.contains([0.0, 0.0, -3.5]));
        let bad = "name = \"x\"\ngeofence_min = [1.0, 0.0, 0.0]\ngeofence_max = [0.0, 1.0, 1.0]\n";
        let e = Site::from_toml(bad).unwrap_err();
        assert!(e.field.starts_with("geofence_min[0]"), "{e}");
        let odd = Site {
            name: "a \"quoted\" site".into(),
            geofence_min: [-0.1, -1e-17, -2.5],
            geofence_max: [1.0 / 3.0, 2.0, 0.1],
        };
        assert_eq!(Site::from_toml(&odd.to_toml()).unwrap(), odd);
    }
}
