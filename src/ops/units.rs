//! `fdi units`: the systemd targets of a plant file, one
//! `fdi@<instance>.target` per `[[motor]]`, printed ([`targets`]) or linked
//! into a `.wants` directory ([`link`]: what the systemd generator does at
//! every boot).

use std::path::Path;

/// The target of each `[[motor]]` of the plant file `config`.
pub fn targets(config: &Path) -> anyhow::Result<Vec<String>> {
    let file = runtime::ConfigFile::load(config)?;
    Ok(file.plant().iter().map(|m| format!("fdi@{}.target", m.instance)).collect())
}

/// Makes `dir/<target>` a link to the template `unit_dir/fdi@.target` for
/// each of `targets`, replacing what was there.
pub fn link(targets: &[String], dir: &Path, unit_dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    let template = unit_dir.join("fdi@.target");
    for t in targets {
        let link = dir.join(t);
        if std::fs::symlink_metadata(&link).is_ok() {
            std::fs::remove_file(&link)?;
        }
        std::os::unix::fs::symlink(&template, &link).map_err(|e| {
            anyhow::anyhow!("cannot link {} → {}: {e}", link.display(), template.display())
        })?;
    }
    Ok(())
}
