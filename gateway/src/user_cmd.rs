//! `ddr user`: manage the console's users in the users file, under its edit lock.

use crate::config::{Config, Overrides};
use crate::web::users::{EditLock, Role, Users};
use std::path::PathBuf;

/// `ddr user`: manage the console's users.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The users file (default: `[web] users_file` from the configuration).
    #[arg(long, global = true)]
    pub(crate) users: Option<PathBuf>,
    /// The configuration file (default: ddr.toml in the current folder, if there is one).
    #[arg(long, env = "DDR_CONFIG", global = true)]
    pub(crate) config: Option<PathBuf>,
    /// The gateway's data folder, as for `ddr serve` (default: from the configuration).
    #[arg(long, global = true)]
    pub(crate) data_dir: Option<PathBuf>,
    #[command(subcommand)]
    pub(crate) action: Action,
}

#[derive(clap::Subcommand, Debug)]
pub(crate) enum Action {
    /// Add a user; asks for the password twice, or reads one line from stdin.
    Add {
        name: String,
        #[arg(long, value_enum)]
        role: RoleArg,
        /// Read the password from the first line of standard input.
        #[arg(long)]
        password_stdin: bool,
    },
    /// List the users and their roles.
    List,
    /// Remove a user; their tokens stop working at once.
    Remove { name: String },
    /// Change a user's role; their tokens stop working at once.
    Role {
        name: String,
        #[arg(long, value_enum)]
        role: RoleArg,
    },
    /// On a fleet, limit the robots an operator may START and STOP (they view the others);
    /// with no robot named, every robot again. Their tokens stop working at once.
    Robots { name: String, robots: Vec<String> },
    /// Change a user's password; their tokens stop working at once.
    Password {
        name: String,
        /// Read the password from the first line of standard input.
        #[arg(long)]
        password_stdin: bool,
    },
}

/// A new password: one line from stdin, or asked twice on the terminal.
fn read_password(name: &str, from_stdin: bool) -> anyhow::Result<String> {
    use anyhow::Context;
    if from_stdin || !std::io::IsTerminal::is_terminal(&std::io::stdin()) {
        let mut line = String::new();
        std::io::stdin()
            .read_line(&mut line)
            .context("cannot read the password")?;
        return Ok(line.trim_end_matches(['\r', '\n']).to_owned());
    }
    let first = rpassword::prompt_password(format!("password for {name}: "))
        .context("cannot read the password")?;
    let again = rpassword::prompt_password("again: ").context("cannot read the password")?;
    anyhow::ensure!(first == again, "the passwords differ");
    Ok(first)
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub(crate) enum RoleArg {
    Operator,
    Viewer,
}

impl From<RoleArg> for Role {
    fn from(r: RoleArg) -> Role {
        match r {
            RoleArg::Operator => Role::Operator,
            RoleArg::Viewer => Role::Viewer,
        }
    }
}

/// Runs `ddr user`.
pub fn run(args: Args) -> anyhow::Result<std::process::ExitCode> {
    let path = match args.users {
        Some(path) => path,
        None => {
            let overrides = Overrides {
                data_dir: args.data_dir.clone(),
                ..Default::default()
            };
            Config::load(args.config.as_deref(), &overrides)?
                .web
                .users_file
        }
    };
    // Asked before the lock is taken: a prompt must not hold up the gateway or another edit.
    let password = match &args.action {
        Action::Add {
            name,
            password_stdin,
            ..
        }
        | Action::Password {
            name,
            password_stdin,
        } => Some(read_password(name, *password_stdin)?),
        Action::List | Action::Remove { .. } | Action::Role { .. } | Action::Robots { .. } => None,
    };
    let _lock = EditLock::take(&path)?;
    let mut users = Users::load(&path)?;
    let password = password.unwrap_or_default();
    match args.action {
        Action::List => {
            for user in users.list() {
                match &user.robots {
                    Some(robots) => {
                        println!(
                            "{}\t{}\t{}",
                            user.name,
                            user.role.as_str(),
                            robots.join(",")
                        )
                    }
                    None => println!("{}\t{}", user.name, user.role.as_str()),
                }
            }
        }
        Action::Remove { name } => {
            users.remove(&name)?;
            users.save()?;
            eprintln!("removed {name}");
        }
        Action::Role { name, role } => {
            users.set_role(&name, role.into())?;
            users.save()?;
            eprintln!("{name} is now {}", Role::from(role).as_str());
        }
        Action::Robots { name, robots } => {
            for robot in &robots {
                anyhow::ensure!(
                    crate::site::config::is_topic_name(robot),
                    "{robot:?} is not a robot name (1 to 64 letters, digits, `_` or `-`)"
                );
            }
            let every = robots.is_empty();
            users.set_robots(&name, (!every).then_some(robots))?;
            users.save()?;
            if every {
                eprintln!("{name} has the same role for every robot");
            } else {
                eprintln!("{name} operates only the robots named");
            }
        }
        Action::Password { name, .. } => {
            users.set_password(&name, &password)?;
            users.save()?;
            eprintln!("changed the password of {name}");
        }
        Action::Add { name, role, .. } => {
            users.add(&name, role.into(), &password)?;
            users.save()?;
            eprintln!("added {name} ({})", Role::from(role).as_str());
        }
    }
    Ok(std::process::ExitCode::SUCCESS)
}
